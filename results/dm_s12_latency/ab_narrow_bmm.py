import sys, numpy as np, torch
import dualmanip.geometric.tracker as TR
from dualmanip.geometric.latency import measure
from dualmanip.geometric.checkpoint import load_checkpoint, default_path
ck = load_checkpoint(default_path(sys.argv[1]))
new = TR._narrow_bmm
old = lambda A, B: A @ B
import dualmanip.geometric.latency as L
seqs_cache = {}
orig_ms = L.make_sequences
def cached(*a, **k):
    key = (a, tuple(k.items()))
    if key not in seqs_cache: seqs_cache[key] = orig_ms(*a, **k)
    return seqs_cache[key]
L.make_sequences = cached
task = {"block_fish": "block-placement", "ultraman_toy": "toy-positioning"}[sys.argv[1]]
for r in range(4):
    for name, fn in (("old", old), ("new", new)):
        TR._narrow_bmm = fn
        d = measure(ck, task, "single-change", updates=40)
        print(name, d["adaptation_latency"]["median_ms"], {k: v["median_ms"] for k, v in d["stages"].items() if k in ("encoder", "sinkhorn", "rigid")}, flush=True)
