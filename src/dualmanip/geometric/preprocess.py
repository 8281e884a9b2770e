"""Observation pre-processing for the geometric loop: segmented fused cloud → cleaned 1024 points.

Per frame, in this order: drop non-finite points; statistical outlier removal on a k-NN graph (a
pykdtree k-d tree: points whose mean neighbour distance is far above the cloud's typical one — flying pixels at
depth edges, stray pixels of a neighbour in the mask); then farthest-point sampling to ``n`` points. When fewer
are visible, random repeats fill the cloud up to ``n`` (``PreprocessConfig.fill_with_repeats``; or every cleaned
point is kept once, a smaller cloud: the encoder's neighbourhoods scale with the point count). Everything is
vectorised; nothing here is reused across frames because the cloud changes every frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pykdtree.kdtree import KDTree

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.template import farthest_point_indices
from dualmanip.types import FloatArray


class EmptyCloudError(InvalidInputError):
    """The segmented cloud is empty or too small to match (object out of view, empty mask)."""


@dataclass(frozen=True)
class PreprocessConfig:
    n_points: int = 1024
    min_points: int = 64  # fewer visible points than this: no correspondence is attempted
    outlier_k: int = 8
    outlier_std: float = 2.5
    max_input_points: int = 12000  # random subset before outlier removal (bounds the k-NN cost)
    # Fewer cleaned points than `n_points`: True fills up to `n_points` with random repeats (training needs it: a
    # batch needs one size); False keeps each point once (a smaller cloud). Measured at run time on the toy's dev
    # episodes (most of its frames have 300-1000 points; median / p90 mm, single-change and continuous): on seeds
    # 100-131, repeats 2.34 / 6.00 and 2.39 / 9.16, kept once 2.13 / 7.04 and 2.55 / 9.68; the worst episodes
    # trade places (seed 101: 16 -> 2 mm, seed 118: under 6 -> 35 mm), and the tracker's own sampling seed moves the
    # p90 as much (seeds 100-115, repeats, tracker seeds 0-2: 14.37, 16.75, 10.62 single-change). On corr-eval's
    # seeds, kept once: 2.50 / 12.09 and 2.54 / 13.48, against 2.78 / 11.03 and 2.34 / 8.50 (the block fish,
    # 3 seeds: 1.25 / 2.17 and 1.04 / 2.69, against 1.25 / 2.17 and 1.34 / 2.48 repeating, on the same frames —
    # 2026-12-21; an earlier comparison had used block frames rendered differently). Not better where it matters (the toy's tail), so the default repeats.
    fill_with_repeats: bool = True


@dataclass(frozen=True)
class Prepared:
    points_m: FloatArray  # (n, 3): n_points, or every cleaned point once when fewer and not `fill_with_repeats`
    source_index: np.ndarray  # (n,) index into the input cloud
    n_visible: int  # points that survived cleaning (before resampling)


def prepare_cloud(
    points_m: FloatArray, rng: np.random.Generator, cfg: PreprocessConfig = PreprocessConfig()
) -> Prepared:
    pts = np.asarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[-1] != 3:
        raise InvalidInputError(f"cloud must have shape (N, 3), got {pts.shape}")
    idx = np.flatnonzero(np.isfinite(pts).all(axis=1))
    if len(idx) < cfg.min_points:
        raise EmptyCloudError(
            f"only {len(idx)} valid points in the segmented cloud (need {cfg.min_points}): object out of view?"
        )
    if len(idx) > cfg.max_input_points:
        idx = np.sort(rng.choice(idx, cfg.max_input_points, replace=False))
    sub = pts[idx]
    d, _ = KDTree(sub).query(sub, k=cfg.outlier_k + 1)
    mean_d = d[:, 1:].mean(axis=1)
    keep = mean_d < np.median(mean_d) + cfg.outlier_std * (np.std(mean_d) + 1e-9)
    idx, sub = idx[keep], sub[keep]
    if len(idx) < cfg.min_points:
        raise EmptyCloudError(f"only {len(idx)} points left after outlier removal (need {cfg.min_points})")
    if len(idx) >= cfg.n_points:
        sel = farthest_point_indices(sub, cfg.n_points, start=int(rng.integers(len(sub))))
    elif cfg.fill_with_repeats:
        sel = np.concatenate([np.arange(len(sub)), rng.choice(len(sub), cfg.n_points - len(sub), replace=True)])
    else:
        sel = np.arange(len(sub))
    return Prepared(sub[sel], idx[sel], len(sub))
