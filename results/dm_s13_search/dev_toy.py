"""Throw-away dev evaluation of session 13: the toy's contact error per target frame on episodes of the object
alone, for one `TrackerConfig.refine_start`. Seeds 100-107 are the dev episodes (corr-eval uses 1000 and up).

    MUJOCO_GL=egl python results/dm_s13_search/dev_toy.py --setting single-change --first-seed 100
    MUJOCO_GL=egl python results/dm_s13_search/dev_toy.py --setting single-change --refine-start network

Rendered episodes are cached in /tmp/dm_s13 (about a minute each to render).
"""

from __future__ import annotations

import argparse
import pickle
from pathlib import Path

import numpy as np

from dualmanip.geometric.checkpoint import default_path, load_checkpoint
from dualmanip.geometric.evaluate import _scored, make_sequences, track
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--setting", default="single-change")
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--refine-start", default="auto")
    ap.add_argument("--verbose", action="store_true")
    a = ap.parse_args()
    cache = Path("/tmp/dm_s13") / f"toy_{a.setting}_{a.first_seed}.pkl"
    if cache.exists():
        seqs = pickle.loads(cache.read_bytes())
    else:
        seed_range = range(a.first_seed, a.first_seed + 8)
        seqs = [s for s in make_sequences("toy-positioning", a.setting, seed_range) if s.targets]
        cache.parent.mkdir(exist_ok=True)
        cache.write_bytes(pickle.dumps(seqs))
    path = GeometricPath(load_checkpoint(default_path("ultraman_toy")), TrackerConfig(refine_start=a.refine_start))
    errors = []
    for seq in seqs:
        for (r, _), target, truth in zip(track(path, seq), seq.targets, seq.truth_m, strict=True):
            pred = np.full((2, 3), np.inf) if r.contacts_world_m is None else _scored(target, r.contacts_world_m)
            e = np.linalg.norm(pred - truth, axis=1)
            errors += list(e)
            if a.verbose:
                print(seq.seed, " ".join(f"{1e3 * x:5.1f}" for x in e))
    e = np.array(errors)
    print(
        f"{a.setting} seeds {a.first_seed}+ refine_start={a.refine_start}: median {1e3 * np.median(e):.1f} mm, "
        f"p90 {1e3 * np.percentile(e, 90):.1f} mm, under 1 cm {100 * np.mean(e < 0.01):.0f} %, {len(e)} contacts"
    )


if __name__ == "__main__":
    main()
