"""Dev evaluation of session 18: the snake's contact error, strict and twist-free, on the dev episodes
(seeds 100-105, both settings; corr-eval uses 1000 and up), for `DeformConfig` overrides.

    MUJOCO_GL=egl python results/dm_s18/dev_snake.py TAG [w_colour=10 ...]

TAG names the episode cache (/tmp/dm_s18/snake_TAG_SETTING.pkl): episodes rendered with one revision of the
snake's appearance must not be scored against another's.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import sys
from pathlib import Path

import numpy as np

from dualmanip.geometric.checkpoint import default_path, load_checkpoint
from dualmanip.geometric.deform import DeformConfig
from dualmanip.geometric.evaluate import Sequence, make_sequences, track
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig

SEEDS = range(100, 106)
VERBOSE = bool(os.environ.get("VERBOSE"))


def episodes(tag: str, setting: str) -> list[Sequence]:
    cache = Path("/tmp/dm_s18") / f"snake_{tag}_{setting}.pkl"
    if not cache.exists():
        seqs = [s for s in make_sequences("snake-placement", setting, SEEDS) if s.targets]
        cache.parent.mkdir(exist_ok=True)
        cache.write_bytes(pickle.dumps(seqs))
    return pickle.loads(cache.read_bytes())


def main() -> None:
    tag = sys.argv[1]
    d = DeformConfig()
    over = {k: type(getattr(d, k))(v) for k, v in (a.split("=") for a in sys.argv[2:])}
    cfg = TrackerConfig(deform=dataclasses.replace(d, **over))
    path = GeometricPath(load_checkpoint(default_path("soft_snake")), cfg)
    for setting in ("single-change", "continuous"):
        strict, free = [], []
        for seq in episodes(tag, setting):
            per = []
            for (r, _), truth, untw in zip(track(path, seq), seq.truth_m, seq.untwisted_m, strict=True):
                pred = np.full((2, 3), np.inf) if r.contacts_world_m is None else r.contacts_world_m
                strict += list(np.linalg.norm(pred - truth, axis=1))
                free += list(np.linalg.norm(pred - untw, axis=1))
                per.append(f"{1e3 * strict[-2]:.0f},{1e3 * strict[-1]:.0f}{'' if r.ok else '(refused)'}")
            if VERBOSE:
                print(f"  seed {seq.seed}: strict mm per target {' '.join(per)}")
        s, f = 1e3 * np.array(strict), 1e3 * np.array(free)
        print(
            f"{tag} {over} {setting}: strict {np.median(s):.2f} / {np.percentile(s, 90):.2f} mm, "
            f"twist-free {np.median(f):.2f} / {np.percentile(f, 90):.2f} mm, {len(s)} contacts",
            flush=True,
        )


if __name__ == "__main__":
    main()
