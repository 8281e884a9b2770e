"""Local rigid refinement of the network's template pose: trimmed point-to-plane ICP of the observation onto
the template (its normals), started from the network's estimate.

The network's rigid estimate (the weighted Procrustes fit of soft correspondences) settles the coarse pose —
heading, which end is which — but its soft averaging leaves a bias of about a centimetre. A few ICP
iterations from that start remove it, as ICP does best when it starts close. The observation goes onto the
template (every observed point has a counterpart on the whole template; the reverse is not true of a partial
view), and the farthest points are trimmed each iteration so a moving limb or a stray pixel does not pull the
fit (pykdtree: a 1024-point query costs 0.14 ms here, SciPy's cKDTree 0.4 ms). Point-to-plane converges
in a few iterations where point-to-point needs tens (measured on the block: 10 point-to-point iterations
left 6.1 mm median contact error, 30 left 4.7 mm). The template's k-d tree is built once per object, in its
normalised frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pykdtree.kdtree import KDTree
from scipy.spatial.transform import Rotation

from dualmanip.geometry import make_T, transform_points, weighted_rigid_fit
from dualmanip.types import FloatArray


@dataclass(frozen=True)
class RefineConfig:
    iterations: int = 5
    point_to_plane: bool = True  # False: point-to-point (Kabsch on the matches)
    keep_fraction: float = 0.8  # each iteration fits the nearest 80 % of the observed points …
    keep_within_m: float = 0.01  # … and any other point this close to the template
    # Stop early once a point-to-plane step moves the template less than this (radians, and the template's
    # normalised length unit — for the block 1e-4 is 3 µm): further iterations would not change the contacts.
    converged: float = 1e-4
    min_points: int = 12  # fewer kept points than this: the pose is left where it is
    # A step larger than this (radians, and the template's normalised length unit) is not taken and ends the fit:
    # the fit is diverging (None: every step is taken). A guard, not a tuning: steps of 0.5-0.7 occur on the toy's
    # dev episodes (seeds 100-115), and capping the part's refinement at 0.5 spoiled seed 107 (20 -> 31-44 mm); 1.0
    # or 2.0 left every dev contact as it was but the diverging one's.
    max_step: float | None = 1.0


def _point_to_plane_step(src: FloatArray, dst: FloatArray, n: FloatArray) -> tuple[FloatArray, float]:
    """The small rigid motion (4, 4) minimising Σ ((R src + t − dst) · n)², linearised in the rotation, and
    the step's size (the larger of its rotation, rad, and its translation). The minimum-norm solution: a
    view of two faces of a box leaves a direction unconstrained, and the minimum-norm step does not move along
    it. It is solved on the 6 x 6 normal equations (a third of the cost of least squares on the N x 6 system
    here), with directions whose singular value is under 1e-4 of the largest — 1e-8 of the normal matrix's —
    left unconstrained. (With 1e-6, as before 2026-12-17, a nearly flat patch's barely constrained directions took
    steps of thousands of template units: on one toy dev episode (seed 113, single-change) the part's refinement
    threw the pose 212 m away, and the tracked start kept it there; a test holds a nearly flat patch's fit.)"""
    A = np.empty((len(src), 6))  # d/d(ω, t) of the signed plane distance: [src × n, n]
    A[:, 0] = src[:, 1] * n[:, 2] - src[:, 2] * n[:, 1]
    A[:, 1] = src[:, 2] * n[:, 0] - src[:, 0] * n[:, 2]
    A[:, 2] = src[:, 0] * n[:, 1] - src[:, 1] * n[:, 0]
    A[:, 3:] = n
    b = ((dst - src) * n).sum(axis=1)
    x, *_ = np.linalg.lstsq(A.T @ A, A.T @ b, rcond=1e-8)
    size = max(float(np.linalg.norm(x[:3])), float(np.linalg.norm(x[3:])))
    return make_T(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:]), size


@dataclass(frozen=True)
class RefinedPose:
    T_world_norm: FloatArray  # the refined pose (a similarity: the template's normalised frame → world)
    rms_m: float  # RMS distance of the kept observed points to their nearest template points, after the fit
    n_kept: int  # observed points the last iteration kept
    # (N,) each observed point's nearest template point at this pose, and its distance (m): the final query
    # that gave ``rms_m``, kept so that a part's refinement need not repeat it
    nearest: np.ndarray
    nearest_m: FloatArray


class TemplateRefiner:
    """Refines ``T_world_norm`` (the template's normalised frame → world, a similarity) on one cloud."""

    def __init__(
        self, template_normalized: FloatArray, normals: FloatArray, scale_m: float, cfg: RefineConfig = RefineConfig()
    ) -> None:
        self.points = np.asarray(template_normalized, float)
        self.normals = np.asarray(normals, float)
        self.tree = KDTree(self.points)
        self.scale_m, self.cfg = scale_m, cfg

    def __call__(self, T_world_norm: FloatArray, cloud_world_m: FloatArray) -> FloatArray:
        return self.fit(T_world_norm, cloud_world_m).T_world_norm

    def fit(self, T_world_norm: FloatArray, cloud_world_m: FloatArray) -> RefinedPose:
        Tn = np.asarray(np.linalg.inv(T_world_norm), dtype=np.float64)  # a similarity: not invert_T
        u = transform_points(Tn, cloud_world_m)  # the cloud in the template's normalised frame
        M = np.eye(4)
        within = self.cfg.keep_within_m / self.scale_m
        kth = min(len(u) - 1, int(np.ceil(self.cfg.keep_fraction * (len(u) - 1))))

        def trimmed(d: FloatArray) -> np.ndarray:  # the nearest `keep_fraction`, and any within `keep_within_m`
            return d <= max(within, float(np.partition(d, kth)[kth]))

        for _ in range(self.cfg.iterations):
            v = transform_points(M, u)
            d, i = self.tree.query(v)
            keep = trimmed(d)
            if keep.sum() < self.cfg.min_points:
                break
            if self.cfg.point_to_plane:
                step, size = _point_to_plane_step(v[keep], self.points[i[keep]], self.normals[i[keep]])
                if self.cfg.max_step is not None and not size <= self.cfg.max_step:  # (NaN: not taken either)
                    break
                M = step @ M
                if size < self.cfg.converged:
                    break
            else:
                M = weighted_rigid_fit(u[keep], self.points[i[keep]], np.ones(int(keep.sum())))
        # x ↦ M T⁻¹ x is the refined normalised coordinate, so the refined pose is T M⁻¹.
        d, i = self.tree.query(transform_points(M, u))  # the residual at the final pose
        kept = trimmed(d)
        rms = float(np.sqrt(np.mean(d[kept] ** 2))) * self.scale_m if kept.any() else float("inf")
        return RefinedPose(T_world_norm @ np.linalg.inv(M), rms, int(kept.sum()), i, d * self.scale_m)


MIN_PART_POINTS = 30  # fewer observed points on the part than this: it is hidden, the whole pose is kept


class PartRefiner:
    """Refines a whole-template pose on one rigid part of an articulated object: the template points of
    ``part_mask`` (M,) — the part the grasp's contacts lie on — and the observed points that the whole-template
    pose puts within ``margin_m`` of them (nearer to them than to any other part).

    The whole-template fit of an articulated object is a compromise between its parts: on the Ultraman toy
    the trimmed ICP of the whole figure leaves the torso, which the grasp holds, several millimetres off
    when the arms and legs are re-posed. Started from that compromise, ICP on the part alone removes it.
    """

    def __init__(
        self,
        whole: TemplateRefiner,
        part_mask: np.ndarray,
        *,
        margin_m: float,
        cfg: RefineConfig = RefineConfig(),
    ) -> None:
        self.whole, self.mask, self.margin_m = whole, np.asarray(part_mask, bool), margin_m
        self.part = TemplateRefiner(whole.points[self.mask], whole.normals[self.mask], whole.scale_m, cfg)

    def coverage(self, T_world_norm: FloatArray, cloud_tree: KDTree, radius_m: float) -> float:
        """The share of the part's template points, posed by ``T_world_norm``, that have an observed point within
        ``radius_m`` (``cloud_tree``: a k-d tree of the observed cloud, world): how much of the part this frame
        sees."""
        part_world = transform_points(np.asarray(T_world_norm, np.float64), self.part.points)
        d, _ = cloud_tree.query(part_world, k=1, distance_upper_bound=radius_m)
        return float(np.mean(d < radius_m))

    def fit(self, whole: RefinedPose, cloud_world_m: FloatArray) -> RefinedPose:
        """The part's refined pose from the whole template's fit ``whole`` of the same cloud; ``whole`` itself
        when too few observed points belong to the part (it is hidden on this frame). The part's points are
        read from the whole fit's final nearest-point query, not queried again."""
        sel = self.mask[whole.nearest] & (whole.nearest_m <= self.margin_m)
        if sel.sum() < max(self.part.cfg.min_points, MIN_PART_POINTS):
            return whole
        return self.part.fit(whole.T_world_norm, cloud_world_m[sel])
