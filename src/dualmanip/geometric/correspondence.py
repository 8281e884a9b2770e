"""The correspondence engine: one frame's cloud → its soft assignment to the template, and the pose.

Per frame: the cloud is cleaned and resampled (:mod:`~dualmanip.geometric.preprocess`), encoded by the
network, assigned to the template by Sinkhorn (the scaling form), and the template's similarity pose
``T_world_norm`` fitted to the assignment (weighted Procrustes). The pose is warm-started from the last
trusted frame; with no warm start, or one that fits badly (``reinit_residual_m``), several heading
hypotheses are tried and the best kept (a *heading search*). What changes once per object (the template's
features, the deformation head's template share) is computed at construction.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, cast

import numpy as np
import torch
from pykdtree.kdtree import KDTree
from torch import nn

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.checkpoint import Checkpoint
from dualmanip.geometric.deform import chromaticity
from dualmanip.geometric.normals import estimate_normals, normal_neighbours
from dualmanip.geometric.preprocess import PreprocessConfig, prepare_cloud
from dualmanip.geometric.sinkhorn import ScaledKernel
from dualmanip.geometric.template import normalizer
from dualmanip.geometry import make_T, transform_points, weighted_rigid_fit, yaw_matrix
from dualmanip.types import FloatArray


@dataclass(frozen=True)
class CorrespondenceConfig:
    """The engine's settings (contract; the measurements behind each default: ``docs/decisions.md``)."""

    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    yaw_hypotheses: int = 8  # heading hypotheses of a search, evenly spaced about the vertical
    log_domain: bool = False  # Sinkhorn in the log domain (True) or the scaling form (same fixed point, cheaper)
    reinit_residual_m: float = 0.015  # a warm start fitting worse than this (m) is abandoned for a heading search
    # A search that improves on the warm start's residual by less than this (m) is not repeated until the warm
    # residual has grown by as much (None: search on every frame over `reinit_residual_m`).
    search_retry_margin_m: float | None = 0.003
    search_batch: int | None = 1  # hypotheses per network pass in a search (None: all in one)
    refine_passes: int = 1  # extra network passes from the fitted pose (each re-centres the observation)
    threads: int | None = None  # torch intra-op threads; None: $DUALMANIP_TORCH_THREADS, else 2
    iterations: int | None = 5  # Sinkhorn iterations (None: the checkpoint's own)
    sinkhorn: Literal["dustbin", "balanced"] = "dustbin"  # balanced: no dustbin (a measured comparison)
    # The residual is the smaller of the rigid fit's and the deformation-adapted template's (X = Â P̂_ref);
    # False: the rigid fit's only.
    deformed_residual: bool = True


@dataclass(frozen=True)
class _Prepared:
    """One frame's observation as the network takes it: the cleaned cloud (world), its k-NN graph and its
    normals (world, None for a network without them)."""

    points_m: FloatArray  # (N, 3)
    n_visible: int
    neighbours: torch.Tensor  # (1, N, k) nearest first, the point itself included
    normals_m: FloatArray | None
    chroma: FloatArray | None  # (N, 2) the points' chromaticity (`deform.chromaticity`), None without colours
    tree: KDTree  # of points_m: built once per frame here, for the k-NN graph and the read-outs' queries


@dataclass(frozen=True)
class Correspondence:
    points_m: FloatArray  # (N, 3) the prepared observation (world)
    # the (N, M) soft assignment as the Sinkhorn left it, A = diag(u) K diag(v) (a batch of one): most frames use
    # only its products, which the tracker takes from K directly; A itself is formed when asked for (`A`)
    assignment: ScaledKernel
    T_world_norm: FloatArray  # template normalised frame → world (incl. scale)
    row_mass: FloatArray  # (N,)
    residual_m: float
    # (N, 3) template-frame coordinates of the observed points (row-normalised A times the template):
    # computed once in the network pass; None for a correspondence built elsewhere.
    canonical_m: FloatArray | None = None
    # (M, 3) P_ref + ΔP_ref in the template's normalised frame (the deformation head's output, float32): see
    # `adapted_m`. None for a correspondence built elsewhere.
    deformed_norm: FloatArray | None = None
    # The prepared observation's normals (N, 3; a network without normals: None) and chromaticity (N, 2; no
    # colours given: None), for the "deform" read-out's fit.
    normals_m: FloatArray | None = None
    chroma: FloatArray | None = None
    # A k-d tree of points_m, the one pre-processing built (None for a correspondence built elsewhere: `points_tree`)
    tree: KDTree | None = None

    @property
    def points_tree(self) -> KDTree:
        """A k-d tree of the observed points: the frame's own, or one built now."""
        return self.tree if self.tree is not None else KDTree(np.ascontiguousarray(self.points_m, np.float64))

    @cached_property
    def A(self) -> FloatArray:
        """(N, M) the soft assignment, rows summing to ≤ 1 (the rest is the dustbin's), formed on first use: a
        frame that reads only its products (the "rigid", "part-rigid" and "deform" read-outs) never forms it."""
        return self.assignment.dense()[0].numpy()

    @property
    def adapted_m(self) -> FloatArray | None:
        """(M, 3) the adapted template P̂_ref in the world (deformation head + rigid estimate): where the
        network puts every template point, seen or not. Computed on demand: most frames read no row of it."""
        return None if self.deformed_norm is None else transform_points(self.T_world_norm, self.deformed_norm)


class CorrespondenceEngine:
    """Correspondence of frames to one object's template, warm-started frame to frame (module docstring).

    ``colour``: compute each point's chromaticity (a read-out that fits colours); ``adapted_template``:
    run the deformation head on every frame even when the residual does not need it (a read-out that reads
    unseen contacts from the adapted template)."""

    def __init__(
        self,
        checkpoint: Checkpoint,
        config: CorrespondenceConfig = CorrespondenceConfig(),
        *,
        seed: int = 0,
        colour: bool = False,
        adapted_template: bool = False,
    ) -> None:
        torch.set_num_threads(config.threads or int(os.environ.get("DUALMANIP_TORCH_THREADS", "2")))
        self.ck, self.cfg = checkpoint, config
        self.net = checkpoint.net.eval()
        self.template = checkpoint.template
        self.T_tmpl_norm = normalizer(self.template)
        self.P_ref = torch.as_tensor(self.template.normalized, dtype=torch.float32).unsqueeze(0)
        with torch.no_grad():
            N_ref = torch.as_tensor(self.template.normals, dtype=torch.float32).unsqueeze(0)
            # Once per object: the template never changes.
            self.F_ref = self.net.encode(self.P_ref, N_ref if self.net.cfg.normals else None)
            self._reference = self.net.inference_reference(self.F_ref[0])  # the template's side of the scores
            # The deformation head's first layer on [F_ref, g_obs, P_ref]: the template's share, once per object.
            first = cast(nn.Linear, self.net.deform[0])
            fd = self.F_ref[0].shape[2]
            W = first.weight
            self._deform_ref = self.F_ref[0] @ W[:, :fd].T + self.P_ref @ W[:, -3:].T + first.bias  # (1, M, 2w)
            self._W_global = W[:, fd:-3]  # (2w, 2w): the observation's global feature
        self.rng = np.random.default_rng(seed)
        self.colour, self.adapted_template = colour, adapted_template
        self.T_world_norm: FloatArray | None = None  # the warm start: the last trusted frame's pose
        # The residual kept after the last heading search, when that search improved on its warm start by less than
        # `search_retry_margin_m` (None: no such search since the residual was last well under the threshold)
        self._futile_search_residual_m: float | None = None

    def reset(self) -> None:
        """Forget the warm start (a new grasp, object or episode)."""
        self.T_world_norm, self._futile_search_residual_m = None, None

    def _run(self, obs: _Prepared, T_world_norm: np.ndarray) -> tuple[list[Correspondence], dict[str, float]]:
        """Correspondence under each warm start in ``T_world_norm`` (K, 4, 4), batched."""
        t0 = time.perf_counter()
        P_world = obs.points_m
        Tn = np.linalg.inv(T_world_norm)  # similarity transforms (template scale): not rigid inverses
        Pn = np.einsum("kij,nj->kni", Tn[:, :3, :3], P_world) + Tn[:, None, :3, 3]
        x = torch.as_tensor(Pn, dtype=torch.float32)
        n_obs = None
        if obs.normals_m is not None:  # turned with the points: the rotations of the similarities
            n_obs = torch.as_tensor(np.einsum("kij,nj->kni", _rotation_of(Tn), obs.normals_m), dtype=torch.float32)
        k = len(T_world_norm)
        with torch.no_grad():
            t1 = time.perf_counter()
            F_obs, g_obs = self.net.encode(x, n_obs, obs.neighbours)
            t2 = time.perf_counter()
            iterations = self.cfg.iterations or self.net.cfg.infer_iterations
            if self.cfg.log_domain or self.cfg.sinkhorn == "balanced":  # the forms kept for measurement: A dense
                A = self.net.assign(
                    F_obs,
                    self.F_ref[0].expand(k, -1, -1),
                    log_domain=self.cfg.log_domain,
                    iterations=iterations,
                    balanced=self.cfg.sinkhorn == "balanced",
                )
                sk = ScaledKernel(A, A.new_ones(A.shape[:2]), A.new_ones((k, A.shape[2])))
            else:
                sk = self.net.assign_scaled(F_obs, self._reference.expand(k, -1, -1), iterations=iterations)
            t3 = time.perf_counter()
            # The paper's adapted template P̂_ref = (P_ref + ΔP_ref) Rᵀ + τ and X = Â P̂_ref: a bending or
            # re-posed object is explained by the deformation head, not only by the rigid fit. It serves the
            # residual and the read-out of unseen contacts; with neither, the head is not run.
            deformed = None
            if self.cfg.deformed_residual or self.adapted_template:
                deformed = self.P_ref + self._deform(g_obs)
            P_ref = self.P_ref.expand(k, -1, -1)
            # Â P_ref and Â (P_ref + ΔP) in one product with the rows' mass, without forming A or Â (rows of Â sum
            # to one, so Â P̂_ref = (Â (P_ref + ΔP)) Rᵀ + τ).
            cols = P_ref if deformed is None else torch.cat([P_ref, deformed], dim=2)
            AP, mass = sk.normalised_products(cols)
            if not bool(torch.isfinite(mass).all()):  # a NaN anywhere in a row reaches its sum
                raise InvalidInputError("the network's correspondence is not finite (non-finite input or weights)")
            Z = AP[..., :3]
            T_fit = np.stack(
                [weighted_rigid_fit(*(a.numpy().astype(float) for a in (Z[i], x[i], mass[i]))) for i in range(k)]
            )  # the weighted Procrustes fit of the correspondences, per hypothesis
            R, t = (
                torch.as_tensor(T_fit[:, :3, :3], dtype=torch.float32),
                torch.as_tensor(T_fit[:, :3, 3], dtype=torch.float32),
            )
            resid = ((Z @ R.transpose(1, 2) + t.unsqueeze(1) - x).norm(dim=2) * mass).sum(1) / mass.sum(1)
            if self.cfg.deformed_residual and deformed is not None:
                # The residual is the better of the two (the head may also predict a poor ΔP).
                X = AP[..., 3:] @ R.transpose(1, 2) + t.unsqueeze(1)
                resid = torch.minimum(resid, ((X - x).norm(dim=2) * mass).sum(1) / mass.sum(1))
        out = []
        for i in range(k):
            T_new = T_world_norm[i] @ T_fit[i]
            out.append(
                Correspondence(
                    P_world,
                    ScaledKernel(sk.K[i : i + 1], sk.u[i : i + 1], sk.v[i : i + 1]),
                    T_new,
                    mass[i].numpy(),
                    float(resid[i]) * self.template.scale_m,
                    Z[i].numpy().astype(float) * self.template.scale_m + self.template.center_m,
                    None if deformed is None else deformed[i].numpy(),
                    obs.normals_m,
                    obs.chroma,
                    obs.tree,
                )
            )
        t4 = time.perf_counter()
        return out, {
            "normalise": 1e3 * (t1 - t0),
            "encoder": 1e3 * (t2 - t1),
            "sinkhorn": 1e3 * (t3 - t2),
            "rigid": 1e3 * (t4 - t3),
        }

    def _deform(self, g_obs: torch.Tensor) -> torch.Tensor:
        """ΔP_ref (K, M, 3) for the observations' global features ``g_obs`` (K, 2w): the network's deformation
        head, with its first layer's template share precomputed (see ``__init__``)."""
        h = self._deform_ref + (g_obs @ self._W_global.T).unsqueeze(1)
        return self.net.deform[1:](h)

    def _search(self, obs: _Prepared) -> tuple[list[Correspondence], dict[str, float]]:
        """Correspondence under every heading hypothesis, ``search_batch`` hypotheses per network pass."""
        T = self._hypotheses(obs.points_m)
        step = self.cfg.search_batch or len(T)
        cands: list[Correspondence] = []
        timing: dict[str, float] = {}
        for i in range(0, len(T), step):
            c, t = self._run(obs, T[i : i + step])
            cands += c
            timing = {k: timing.get(k, 0.0) + v for k, v in t.items()}
        return cands, timing

    def _hypotheses(self, P_world: FloatArray) -> np.ndarray:
        c = P_world.mean(axis=0)
        Ts = []
        for yaw in np.linspace(0, 2 * np.pi, self.cfg.yaw_hypotheses, endpoint=False):
            R = yaw_matrix(yaw)
            T_world_tmpl = make_T(R, c - R @ self.template.center_m)
            Ts.append(T_world_tmpl @ self.T_tmpl_norm)
        return np.stack(Ts)

    def _pick(self, cands: list[Correspondence]) -> Correspondence:
        """Lowest residual — but among near-ties (a near-symmetric object fits well flipped end for end)
        the heading closest to the last trusted one, so source and target frames share one template frame
        and transfer stays consistent."""
        best = min(cands, key=lambda c: c.residual_m)
        if self.T_world_norm is None:
            return best
        ties = [c for c in cands if c.residual_m <= 1.25 * best.residual_m + 0.001]
        R_last = _rotation_of(self.T_world_norm)
        return max(
            ties,
            key=lambda c: float(np.trace(R_last.T @ _rotation_of(c.T_world_norm))),
        )

    def _prepare(
        self, cloud_world_m: FloatArray, viewpoints_world_m: FloatArray | None, colors_rgb: np.ndarray | None = None
    ) -> _Prepared:
        """The cleaned, resampled cloud with its k-NN graph (queried once, here, for the encoder and the
        normals), for a network that takes them its normals turned toward ``viewpoints_world_m``, and the
        points' chromaticity when ``colors_rgb`` (one colour per input point) is given."""
        prep = prepare_cloud(cloud_world_m, self.rng, self.cfg.preprocess)
        pts = prep.points_m
        k = self.net.encoder.neighbourhood(len(pts))
        if self.net.cfg.normals:
            k = max(k, normal_neighbours(len(pts)))
        tree = KDTree(pts)
        nb = tree.query(pts, k=k)[1].reshape(len(pts), k)
        normals = None
        if self.net.cfg.normals:
            if viewpoints_world_m is None:
                raise InvalidInputError(
                    f"the {self.template.name} checkpoint takes surface normals: pass the camera position of "
                    "every point (viewpoints_world_m)"
                )
            vp = np.asarray(viewpoints_world_m, dtype=np.float64)
            if vp.shape != (3,):  # one for all points, or one per point
                vp = _per_point(vp, cloud_world_m, prep.source_index, "viewpoints (or one (3,) for all)")
            normals = estimate_normals(pts, vp, neighbours=nb)
        chroma = None
        if colors_rgb is not None and self.colour:  # only the "deform" read-out uses colour
            chroma = chromaticity(_per_point(np.asarray(colors_rgb), cloud_world_m, prep.source_index, "colours"))
        return _Prepared(pts, prep.n_visible, torch.as_tensor(nb.astype(np.int64)).unsqueeze(0), normals, chroma, tree)

    def correspond(
        self,
        cloud_world_m: FloatArray,
        viewpoints_world_m: FloatArray | None = None,
        colors_rgb: np.ndarray | None = None,
    ) -> tuple[Correspondence, dict[str, float], int]:
        """Correspondence for one frame (warm-started from the last; a hypothesis search at the first).
        ``viewpoints_world_m``: the position (3,) of the camera that saw each point ((N, 3), or (3,) for all) —
        needed by a checkpoint that takes normals (``NetConfig.normals``), ignored by the others.
        ``colors_rgb``: (N, 3) each point's colour — used by the "deform" read-out (optional: without it that
        fit is depth-only), ignored by the others."""
        t0 = time.perf_counter()
        obs = self._prepare(cloud_world_m, viewpoints_world_m, colors_rgb)
        t_prep = 1e3 * (time.perf_counter() - t0)
        corr = None
        if self.T_world_norm is not None:
            warm, timing = self._run(obs, self.T_world_norm[None])
            corr = warm[0]
        margin = self.cfg.search_retry_margin_m or 0.0
        if corr is None or (corr.residual_m > self.cfg.reinit_residual_m and not self._search_futile(corr.residual_m)):
            # No warm start, or the object moved too far since the last trusted frame: search headings.
            cands, timing = self._search(obs)
            best = self._pick(cands)
            for _ in range(self.cfg.refine_passes):
                best = self._run(obs, best.T_world_norm[None])[0][0]
            futile = corr is not None and best.residual_m >= corr.residual_m - margin
            if corr is None or best.residual_m < corr.residual_m:
                corr = best
            self._futile_search_residual_m = corr.residual_m if futile else None
            timing["reinitialised"] = 1.0
        else:
            if corr.residual_m <= self.cfg.reinit_residual_m - margin:
                self._futile_search_residual_m = None  # well back under the threshold: the next search is a new one
            for _ in range(self.cfg.refine_passes - 1):
                corr = self._run(obs, corr.T_world_norm[None])[0][0]
        timing["preprocess"] = t_prep
        return corr, timing, obs.n_visible

    def _search_futile(self, residual_m: float) -> bool:
        """True while the last heading search improved on its warm start by less than ``search_retry_margin_m`` and
        the warm start's residual has not grown by as much since: the same search would fail again."""
        last = self._futile_search_residual_m
        margin = self.cfg.search_retry_margin_m
        return last is not None and margin is not None and residual_m <= last + margin


def _per_point(values: np.ndarray, cloud_world_m: FloatArray, index: np.ndarray, what: str) -> np.ndarray:
    """``values`` given one per input point (the cloud's shape), at the prepared cloud's points ``index``."""
    if values.shape != np.shape(cloud_world_m):
        raise InvalidInputError(f"{what} must be one per point {np.shape(cloud_world_m)}, got {values.shape}")
    return values[index]


def _rotation_of(T_similarity: FloatArray) -> FloatArray:
    """The rotation (..., 3, 3) of similarity transforms (..., 4, 4): the linear part with the scale divided
    out."""
    M = T_similarity[..., :3, :3]
    return M / np.cbrt(np.linalg.det(M))[..., None, None]


def canonical_coords(corr: Correspondence, template_points_m: FloatArray) -> FloatArray:
    """(N, 3) template-frame coordinates of the observed points: row-normalised ``A`` times ``P_ref``."""
    if corr.canonical_m is not None:
        return corr.canonical_m
    return (corr.A / np.maximum(corr.A.sum(axis=1, keepdims=True), 1e-12)) @ template_points_m
