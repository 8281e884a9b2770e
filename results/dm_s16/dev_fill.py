"""Throw-away dev evaluation of session 16: the toy's contact error on dev episodes (seeds 100-131; corr-eval uses
1000 and up) with `PreprocessConfig.fill_with_repeats` on or off, per block of 8 episodes and over all, and the
worst episodes.

    MUJOCO_GL=egl python results/dm_s16/dev_fill.py fill=1 seed=0
    MUJOCO_GL=egl python results/dm_s16/dev_fill.py fill=0 firsts=100,108

Episodes are rendered and cached by results/dm_s14_scoring/dev_variant.py (/tmp/dm_s13, about 2.5 minutes per 8).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from dualmanip.geometric.checkpoint import default_path, load_checkpoint
from dualmanip.geometric.evaluate import track
from dualmanip.geometric.preprocess import PreprocessConfig
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig

_spec = importlib.util.spec_from_file_location(
    "dev_variant", Path(__file__).resolve().parents[1] / "dm_s14_scoring" / "dev_variant.py"
)
assert _spec is not None and _spec.loader is not None
dv = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dv)

args = dict(a.split("=") for a in sys.argv[1:])
fill = args.get("fill", "0") == "1"
seed = int(args.get("seed", 0))
firsts = tuple(int(x) for x in args.get("firsts", "100,108,116,124").split(","))
obj = args.get("obj", "ultraman_toy")
for setting in args.get("settings", "single-change,continuous").split(","):
    path = GeometricPath(
        load_checkpoint(default_path(obj)),
        TrackerConfig(preprocess=PreprocessConfig(fill_with_repeats=fill)),
        seed=seed,
    )
    per = {}
    for seq in [s for f in firsts for s in dv.episodes(setting, f)]:
        for (r, _), truth in zip(track(path, seq), seq.truth_m, strict=True):
            pred = np.full((2, 3), np.inf) if r.contacts_world_m is None else r.contacts_world_m
            per.setdefault(seq.seed, []).extend(1e3 * np.linalg.norm(pred - truth, axis=1))
    for lo in firsts:
        e = np.concatenate([per[s] for s in per if lo <= s < lo + 8])
        print(f"  fill={fill} seed={seed} {setting} block {lo}: {np.median(e):.2f} / {np.percentile(e, 90):.2f}")
    e = np.concatenate(list(per.values()))
    print(
        f"fill={fill} seed={seed} {setting} all: {np.median(e):.2f} / {np.percentile(e, 90):.2f} max {e.max():.0f} n={len(e)}",
        flush=True,
    )
    print("  worst seeds:", sorted(((round(max(v), 1), s) for s, v in per.items()), reverse=True)[:6], flush=True)
