"""Throw-away harness of session 17: every recorded frame (`rec.py`) through the tracker, twice; the second pass
timed, each update just after the reference workload. Writes the contacts (.npy) for an equivalence check and
prints the median update, reference, their ratio and the stages. Alternate two revisions through a worktree:

    PYTHONPATH=WORKTREE/src MUJOCO_GL=egl python results/dm_s17/harness/prof.py snake /tmp/A.npy
    MUJOCO_GL=egl python results/dm_s17/harness/prof.py snake /tmp/B.npy

then compare the two arrays. `profile` as a third argument prints a cProfile of the second pass instead.
"""

from __future__ import annotations

import cProfile
import pickle
import pstats
import sys
import time
from pathlib import Path

import numpy as np

from dualmanip.geometric.checkpoint import default_path, load_checkpoint
from dualmanip.geometric.latency import reference_workload
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig

NAMES = {"snake": "soft_snake", "toy": "ultraman_toy", "block": "block_fish"}
obj = sys.argv[1]
seqs = pickle.loads((Path("/tmp/s17") / f"rec_{obj}.pkl").read_bytes())
ck = load_checkpoint(default_path(NAMES[obj]), expect_object=NAMES[obj].replace("_", " "))
path = GeometricPath(ck, TrackerConfig(threads=2))
ref = reference_workload()
ref()


def run(timed: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, list[float]]]:
    out, ms, refs, stages = [], [], [], {}
    for seq in seqs:
        path.reset()
        path.set_grasp(seq.source.noisy_m, seq.T_world_grasp, seq.contacts_m, seq.source.viewpoints_m, seq.source.rgb)
        for f in [f for b, t in zip(seq.between, seq.targets, strict=True) for f in [*b, t]]:
            t0 = time.perf_counter()
            if timed:
                ref()
            t1 = time.perf_counter()
            r = path.update(f.noisy_m, f.viewpoints_m, f.rgb)
            ms.append(1e3 * (time.perf_counter() - t1))
            refs.append(1e3 * (t1 - t0))
            for k, v in r.timings_ms.items():
                stages.setdefault(k, []).append(v)
            out.append(np.full(6, np.nan) if r.contacts_world_m is None else np.ravel(r.contacts_world_m))
    return np.array(out), np.array(ms), np.array(refs), stages


run(False)  # warm-up: compiled kernels, allocator, thread pools
if sys.argv[3:] == ["profile"]:
    profile = cProfile.Profile()
    profile.enable()
    run(False)
    profile.disable()
    pstats.Stats(profile).sort_stats("tottime").print_stats(35)
else:
    contacts, ms, refs, stages = run(True)
    np.save(sys.argv[2], contacts)
    shown = ("preprocess", "encoder", "sinkhorn", "rigid", "transfer")
    print(
        f"{obj}: median {np.median(ms):.2f} ms, reference {np.median(refs):.2f}, ratio {np.median(ms / refs):.2f}  "
        + " ".join(f"{k}={np.median(v):.2f}" for k, v in stages.items() if k in shown)
    )
