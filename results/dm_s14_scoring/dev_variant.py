"""Throw-away dev evaluation of session 14: the toy's contact error, scored as predicted (corr-eval's rule since
session 14), on 16 dev episodes (seeds 100-115; corr-eval uses 1000 and up), for `TrackerConfig` overrides.

    MUJOCO_GL=egl python results/dm_s14_scoring/dev_variant.py part_margin_m=0.02
    MUJOCO_GL=egl python results/dm_s14_scoring/dev_variant.py part_margin_m=0.02 refine_start=network

Rendered episodes are cached in /tmp/dm_s13 (shared with results/dm_s13_search/dev_toy.py; about half a minute
each to render).
"""

from __future__ import annotations

import pickle
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dualmanip.geometric.checkpoint import default_path, load_checkpoint
from dualmanip.geometric.evaluate import Frame, Sequence, make_sequences, track
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig
from dualmanip.types import FloatArray as Array


def episodes(setting: str, first: int) -> list[Sequence]:
    cache = Path("/tmp/dm_s13") / f"toy_{setting}_{first}.pkl"
    if not cache.exists():
        seqs = [s for s in make_sequences("toy-positioning", setting, range(first, first + 8)) if s.targets]
        cache.parent.mkdir(exist_ok=True)
        cache.write_bytes(pickle.dumps(seqs))
    return pickle.loads(cache.read_bytes())


def predictions(setting: str, firsts: tuple[int, ...], cfg: TrackerConfig) -> Iterator[tuple[int, Frame, Array, Array]]:
    """(seed, target frame, truth (2, 3), prediction (2, 3); inf where none) for every target frame of the dev
    episodes from ``firsts``, one tracker run over them in order."""
    path = GeometricPath(load_checkpoint(default_path("ultraman_toy")), cfg)
    for seq in [s for first in firsts for s in episodes(setting, first)]:
        for (r, _), target, truth in zip(track(path, seq), seq.targets, seq.truth_m, strict=True):
            yield seq.seed, target, truth, np.full((2, 3), np.inf) if r.contacts_world_m is None else r.contacts_world_m


def main() -> None:
    defaults = TrackerConfig()
    overrides: dict[str, object] = {}
    for arg in sys.argv[1:]:
        key, value = arg.split("=")
        overrides[key] = type(getattr(defaults, key))(value)
    cfg = TrackerConfig(**overrides)  # type: ignore[arg-type]
    for setting in ("single-change", "continuous"):
        errors = [
            e
            for _, _, truth, pred in predictions(setting, (100, 108), cfg)
            for e in np.linalg.norm(pred - truth, axis=1)
        ]
        e = 1e3 * np.array(errors)
        print(
            f"{overrides} {setting}: {np.median(e):.2f} / {np.percentile(e, 90):.2f} mm, "
            f"under 1 cm {100 * np.mean(e < 10):.0f} %, {len(e)} contacts"
        )


if __name__ == "__main__":
    main()
