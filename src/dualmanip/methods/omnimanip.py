"""OmniManip-like baseline: object-level rigid 6-D pose tracking moves the grasp (paper, "Baselines" (2)).

The object's cloud on the scene the plan was made on is the reference model (outliers removed, per-point
normals). Every camera frame — from the moment the semantic request is made, so the
pose is current when the plan arrives — the newly observed cloud is registered to the model by
point-to-plane ICP (SciPy k-d tree; Huber-weighted Gauss–Newton on se(3); the correspondence radius
shrinks from ``max_corr_m`` to ``min_corr_m``), warm-started from the previous pose. The observation is
registered onto the model rather than the model onto the observation, so a view the gripper partly hides
still matches one part of a complete model. When the warm start ends in a poor fit (fitness: the share of
observed points within ``inlier_m`` of the model) a second start from the centroid offset is tried and
the better kept; a fit still below ``min_fitness`` is a lost frame.

The tracked pose ``T_now_ref`` moves the planned grasp rigidly (``T_now_ref @ T_world_grasp``; tilts below
the shared threshold levelled, :func:`~dualmanip.methods.levelling.level_small_tilt`) and carries the grounded
region; the proposal goes through feasibility and the gate, with the fitness as confidence.
A deforming or articulated object is, by construction, tracked as one rigid body — that is the idea.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dualmanip.geometry import invert_T, pca_normals
from dualmanip.methods.adapter import Adaptation, Adapter, Lost, Proposal, carry_region
from dualmanip.methods.levelling import level_small_tilt
from dualmanip.methods.semantic_job import SemanticResult, Snapshot
from dualmanip.types import FloatArray, Observation


@dataclass(frozen=True)
class ICPConfig:
    max_iterations: int = 30
    max_corr_m: float = 0.03  # correspondence radius at the first iteration …
    min_corr_m: float = 0.006  # … shrinking to this
    huber_m: float = 0.003
    converged_m: float = 1e-5  # stop when the update moves points less than this
    inlier_m: float = 0.005  # fitness: observed points this close to the model
    max_normal_deg: float = 45.0  # correspondences whose normals disagree more are rejected


@dataclass(frozen=True)
class OmniManipConfig:
    icp: ICPConfig = field(default_factory=ICPConfig)
    model_points: int = 4000  # the whole cleaned cloud of the planned view, up to this many points
    observed_points: int = 512
    min_points: int = 30
    normal_k: int = 16
    min_fitness: float = 0.5


@dataclass(frozen=True)
class RigidFit:
    """``T_model_obs`` (4, 4): observed points → model frame; ``fitness`` in [0, 1]; ``rmse_m`` of inliers."""

    T_model_obs: FloatArray
    fitness: float
    rmse_m: float


class PointToPlaneICP:
    """Registers observed clouds onto one fixed model cloud (its k-d tree and normals built once)."""

    def __init__(self, model_m: FloatArray, normals: FloatArray, config: ICPConfig = ICPConfig()) -> None:
        self.model, self.normals, self.config = model_m, normals, config
        self.tree = cKDTree(model_m)

    def fit(self, obs_m: FloatArray, T_init: FloatArray, obs_normals: FloatArray | None = None) -> RigidFit:
        """``obs_normals`` (N, 3), unoriented: pairs whose normals differ by more than ``max_normal_deg``
        are rejected (a side of the object the model never saw must not pull on its top)."""
        c = self.config
        T = T_init.copy()
        cos_max = np.cos(np.deg2rad(c.max_normal_deg))
        radii = np.geomspace(c.max_corr_m, c.min_corr_m, c.max_iterations)
        for radius in radii:
            src = obs_m @ T[:3, :3].T + T[:3, 3]
            d, j = self.tree.query(src, distance_upper_bound=radius)
            m = np.isfinite(d)
            if obs_normals is not None:
                jj = np.minimum(j, len(self.model) - 1)
                m &= np.abs(np.einsum("ij,ij->i", obs_normals @ T[:3, :3].T, self.normals[jj])) > cos_max
            if m.sum() < 6:
                break
            p, q, n = src[m], self.model[j[m]], self.normals[j[m]]
            r = np.einsum("ij,ij->i", p - q, n)
            w = np.where(np.abs(r) < c.huber_m, 1.0, c.huber_m / np.maximum(np.abs(r), 1e-12))
            A = np.concatenate([np.cross(p, n), n], axis=1)
            x = np.linalg.lstsq(A * w[:, None] ** 0.5, -r * w**0.5, rcond=None)[0]
            dT = np.eye(4)
            dT[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
            dT[:3, 3] = x[3:]
            T = dT @ T
            if np.linalg.norm(x[3:]) + np.linalg.norm(x[:3]) * 0.1 < c.converged_m:
                break
        src = obs_m @ T[:3, :3].T + T[:3, 3]
        d, _ = self.tree.query(src)
        inl = d < c.inlier_m
        rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("inf")
        return RigidFit(T, float(inl.mean()), rmse)


class OmniManip(Adapter):
    name = "omnimanip"

    def __init__(self, config: OmniManipConfig = OmniManipConfig()) -> None:
        self.om = config
        self._model_snap: Snapshot | None = None

    # -- hooks -------------------------------------------------------------------------------------------------
    def observe(self, obs: Observation) -> None:
        snap = self.loop.pending_snapshot
        if snap is not None:
            if snap is not self._model_snap:
                self._set_model(snap)
            self._track(obs)

    def begin(self, result: SemanticResult, obs: Observation) -> None:
        if result.snapshot is not self._model_snap:
            self._set_model(result.snapshot)
        self._T_grasp_ref = np.array(result.verdict.T_world_grasp)

    def adapt(self, obs: Observation, T_pursued: FloatArray | None) -> Adaptation:
        if self._icp is None:
            return Lost("the planned view had too few object points for a pose model")
        tracked = self._track(obs)
        if isinstance(tracked, Lost):
            return tracked
        pts, fit = tracked
        region = carry_region(self._region_ref, self.T_now_ref, pts, self.loop.config.region_radius_m)
        return Proposal(self._T_grasp_now @ self._T_grasp_ref, pts, region, fit.fitness)

    # -- tracking ----------------------------------------------------------------------------------------------
    def _set_model(self, snap: Snapshot) -> None:
        self._model_snap = snap
        self.T_now_ref = np.eye(4)
        self._region_ref = snap.view.points_m[snap.view.in_region]
        self._rng = np.random.default_rng(0)
        model = _cleaned(snap.view.points_m, self.om.model_points, self._rng)
        if len(model) < self.om.min_points:
            self._icp = None
            return
        self._icp = PointToPlaneICP(model, pca_normals(model, self.om.normal_k), self.om.icp)

    def _track(self, obs: Observation) -> tuple[FloatArray, RigidFit] | Lost:
        """Register this frame's object cloud; on success update ``T_now_ref`` and return the full cloud."""
        if self._icp is None:
            return Lost("no pose model")
        pts = self.loop.current_view(obs).points_m
        sub = _cleaned(pts, self.om.observed_points, self._rng)
        if len(sub) < self.om.min_points:
            return Lost(f"only {len(sub)} object points observed (need {self.om.min_points})")
        T0 = invert_T(self.T_now_ref)
        normals = pca_normals(sub, self.om.normal_k)
        fit = self._icp.fit(sub, T0, normals)
        if fit.fitness < self.om.min_fitness:  # second start: the warm rotation, centroids aligned
            T1 = T0.copy()
            T1[:3, 3] += self._icp.model.mean(0) - (sub @ T0[:3, :3].T + T0[:3, 3]).mean(0)
            alt = self._icp.fit(sub, T1, normals)
            fit = alt if alt.fitness > fit.fitness else fit
            self.loop.rename_work(f"{self.work_prefix}.adapt-retry")
        if fit.fitness < self.om.min_fitness:
            return Lost(f"pose tracking lost (fitness {fit.fitness:.2f} < {self.om.min_fitness})")
        self.T_now_ref = invert_T(fit.T_model_obs)
        self._T_grasp_now = level_small_tilt(
            self.T_now_ref, self._icp.model.mean(0), np.deg2rad(self.loop.config.min_tilt_deg)
        )
        return pts, fit


def _cleaned(points_m: FloatArray, n: int, rng: np.random.Generator, *, k: int = 8, n_std: float = 2.5) -> FloatArray:
    """Statistical outlier removal (mean k-NN distance), then a uniform random subset of at most ``n``.
    Uniform, not farthest-point: farthest-point sampling favours exactly the noisiest points."""
    pts = points_m[np.isfinite(points_m).all(axis=1)]
    if len(pts) <= k:
        return pts
    d, _ = cKDTree(pts).query(pts, k=k + 1)
    md = d[:, 1:].mean(axis=1)
    pts = pts[md < np.median(md) + n_std * md.std()]
    return pts[np.sort(rng.choice(len(pts), n, replace=False))] if len(pts) > n else pts
