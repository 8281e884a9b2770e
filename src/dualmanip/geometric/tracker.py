"""The geometric path at run time: per frame, segmented cloud → correspondence → transferred grasp.

:class:`GeometricPath` holds what changes once per grasp (the template's features, the source
assignment rows of the two contacts, the source grasp frame) and what carries from frame to frame (the
warm-start pose of the template in the world). The first frame of a grasp has no warm start: several
yaw hypotheses are scored in one batch and the best kept. Every result carries a confidence and a
reason, so bad input (empty cloud, far-away or garbage points) routes to fallback instead of producing a
confident wrong grasp.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Literal, cast

import numpy as np
import torch
from pykdtree.kdtree import KDTree
from torch import nn

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.checkpoint import Checkpoint
from dualmanip.geometric.deform import Anchors, DeformationGraph, DeformConfig, Observation, chromaticity
from dualmanip.geometric.normals import estimate_normals, normal_neighbours
from dualmanip.geometric.preprocess import PreprocessConfig, prepare_cloud
from dualmanip.geometric.refine import PartRefiner, RefineConfig, TemplateRefiner
from dualmanip.geometric.roll import RoundnessConfig, fit_tube, pinch_about_axis, roll_to_source
from dualmanip.geometric.samples import normalizer
from dualmanip.geometric.sinkhorn import ScaledKernel
from dualmanip.geometric.transfer import (
    LocalFit,
    SourceGrasp,
    contact_canonical,
    contact_rows,
    local_fit,
    make_source_grasp,
    reconstruct_grasp,
    transfer_contacts,
    transfer_contacts_canonical,
    transfer_contacts_local,
)
from dualmanip.geometry import make_T, transform_points, weighted_rigid_fit, yaw_matrix
from dualmanip.types import FloatArray


@dataclass(frozen=True)
class TrackerConfig:
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    yaw_hypotheses: int = 8
    log_domain: bool = False  # inference uses the scaling form (same fixed point, ~8x cheaper)
    min_confidence: float = 0.35
    max_residual_m: float = 0.02  # mean distance of the rigidly mapped canonical points to the cloud
    reinit_residual_m: float = 0.015  # above this, the warm start is abandoned for a heading search
    # A heading search that improves on the warm start's residual by less than this is not repeated on the next
    # frames until the warm start's residual has grown by as much (None: search on every frame over
    # `reinit_residual_m`). A bent snake's warm residual hovers at 15-16 mm: it searched on 8 of 20 frames of
    # `dualmanip latency`, 250 ms each, and every search kept the warm start.
    search_retry_margin_m: float | None = 0.003
    # Heading hypotheses per network pass in a search (None: all in one batch). Each hypothesis's assignment is a 4 MB
    # (1024 x 1024) matrix; a batch of 8 makes 32 MB temporaries, which glibc serves from fresh pages (mmap) every
    # time. Measured on the snake's continuous frames (3 episodes, 6 searches): 145-170 ms a search in one batch,
    # with 28-32 thousand page faults, against 89-96 ms one hypothesis at a time (2, 4: 87-105 ms); the same
    # candidates to 1e-7 m.
    search_batch: int | None = 1
    refine_passes: int = 1  # extra passes from the refined pose (each re-centres the observation)
    # "canonical": nearest target in template coordinates; "affinity": the paper's argmax of A_s A_tᵀ;
    # "local-rigid": each contact moved by the rigid motion of its neighbourhood's correspondences;
    # "rigid": both contacts carried by the network's rigid estimate (R_t, τ_t) of the whole template
    # (the weighted Procrustes fit of all points' correspondences), refined by `refine`, seen or not;
    # "part-rigid": "rigid", then the pose refined again on the part the contacts lie on (the template points
    # of their geoms; `PartRefiner`) — for an articulated object, whose whole-template fit compromises between
    # parts that moved differently;
    # "deform": the template fitted frame to frame as an embedded deformation graph (`deform.py`) — bent onto the
    # network's correspondences, the observed surface and, given colours, the grasp frame's colours — and the
    # contacts moved with it, seen or not;
    # "auto": "rigid" for a rigid object (or when the checkpoint names no task), "part-rigid" for an
    # articulated one, "deform" for a deformable one.
    # Chosen by `dualmanip corr-eval` measurements (see the closing notes / README).
    transfer: Literal["auto", "canonical", "affinity", "local-rigid", "rigid", "part-rigid", "deform"] = "auto"
    deform: DeformConfig = field(default_factory=DeformConfig)  # "deform": the graph and its fit
    # "deform": when the template fitted to the grasp's frame is a round tube about the pads' axis, the grasp is
    # rebuilt from the contacts turned back about the tube's axis (`roll.py`); None: always from the contacts
    roll_round_parts: RoundnessConfig | None = field(default_factory=RoundnessConfig)
    # "rigid": trimmed point-to-plane ICP of the observation onto the template from the network's pose (None:
    # the network's pose as it is)
    refine: RefineConfig | None = field(default_factory=RefineConfig)
    # "rigid", "part-rigid": where the refinement starts. "tracked": from the last frame's refined pose, carried by the
    # network's motion since that frame (T_t T_{t-1}⁻¹ of its rigid estimates; a heading search's jump restarts it
    # from the network's pose), so the fit follows the object instead of being re-derived from the network's pose
    # each frame; "network": from the network's pose each frame; "auto": "tracked" for "part-rigid", "network" for
    # "rigid". Measured (median / p90 mm): on the toy's dev episodes (seeds 100-107) "tracked" gave 4.7 / 13.3
    # single-change and 5.0 / 16.0 continuous, against 6.3 / 37.7 and 6.4 / 16.1 — on three of eight single-change
    # episodes the whole-template refinement from the network's pose slid 2-7 cm onto the re-posed limbs on every
    # frame, while the network's own pose stayed about 1 cm off; on corr-eval's toy seeds 3.7 / 15.4 and 3.7 / 15.3,
    # against 3.7 / 16.5 and 4.6 / 22.0 (but under 1 cm single-change 66 % against 78 %: a slow drift on two
    # episodes). The rigid block gains nothing (3 seeds: 2.9 / 6.7 and 2.1 / 5.3, against 2.6 / 6.7 and 2.1 / 3.6).
    refine_start: Literal["auto", "tracked", "network"] = "auto"
    # "part-rigid": the part's own refinement, and how near (under the whole-template pose) an observed point
    # must be to the part's template points to count as the part's. 2 cm, with the tracked start, chosen on 16 toy
    # dev episodes (seeds 100-115; `results/dm_s14_scoring/dev_variant.py`), contacts scored as predicted (median /
    # p90 mm, single-change and continuous): 1.5 cm 2.36 / 17.03 and 2.01 / 8.65; 2 cm 2.37 / 14.37 and 2.10 / 8.37;
    # 2.5 cm 2.77 / 16.49 and 2.10 / 8.65; 3 cm 2.77 / 16.49 and 2.16 / 8.65. On corr-eval's seeds: 2.78 / 11.03
    # and 2.34 / 8.50, against 2.49 / 10.36 and 2.29 / 10.18 at 3 cm. (Session 13 chose 3 cm on 8 dev episodes
    # scored by corr-eval's earlier rule, which moved predictions within 15 mm of the cloud onto it.)
    part_refine: RefineConfig = field(default_factory=RefineConfig)
    part_margin_m: float = 0.02
    # "part-rigid": a frame is passed on only when at least this share of the grasped part's template points has an
    # observed point within `part_coverage_radius_m` under the refined pose (None: no such check). A part seen this
    # little is fitted confidently and wrongly: on the toy's dev episodes (seeds 100-131) every passed single-change
    # frame with a contact over 2 cm off (seeds 107 and 113: 5 of 128 contacts, 20-75 mm, confidence 0.73-0.77) had
    # 0.106-0.122 of its torso seen, and every frame under 5 mm 0.21 or more. At 0.15 those frames are refused (none
    # passed over 2 cm; 92 % of frames passed, one good frame refused); continuous, 98 % passed, one good frame
    # refused, and its 7 contacts over 2 cm (seeds 100, 103, 125, 129: coverage 0.22-0.37) are not caught
    # (`results/dm_s17/dev_routed.py`). Confirmed on corr-eval's 8 seeds: continuous, 2 of 32 frames refused, one
    # with both contacts 22-24 mm off (coverage 0.144) and one good (contacts over 2 cm passed: 3 -> 1 of 64);
    # single-change, none refused (its two wrong contacts, seed 1006, have 0.24-0.26 of the torso seen). The check
    # cost 0.17 ms a toy frame (2026-12-21), building a k-d tree of the 1024-point cloud and querying it with the
    # torso's points; it now queries pre-processing's own tree (`Correspondence.points_tree`): 0.085 -> 0.055 ms
    # (min of 7 x 300 calls, 2026-12-21, the same coverage to the bit).
    min_part_coverage: float | None = 0.15
    part_coverage_radius_m: float = 0.005
    # "part-rigid": iterations of the whole template's refinement, which only seeds the part's (None: those of
    # `refine`). Three, measured on corr-eval's toy frames (8 seeds; median / p90 mm): single-change 3.7 / 16.5
    # against 4.0 / 16.5 with five, continuous 4.6 / 22.0 against 4.8 / 22.4 — within noise — for about 0.6 ms
    # less per frame.
    part_whole_iterations: int | None = 3
    local_radius_m: float = 0.03  # "local-rigid": the neighbourhood (canonical distance) of each contact
    canonical_tol_m: float = 0.01  # canonical-coordinate mismatch at which confidence halves
    # Contacts closer than this (a thin part's two faces) give no closing direction: the source's closing
    # axis is rotated by the network's rigid estimate instead (see reconstruct_grasp).
    min_contact_separation_m: float = 0.02
    threads: int | None = None  # torch intra-op threads; None: $DUALMANIP_TORCH_THREADS, else 2
    # Sinkhorn iterations at run time (None: the checkpoint's own, 15). Five: measured by `dualmanip corr-eval`
    # on the same frames, 5 and 15 are within noise of each other (block fish single-change 2.6 / 6.7 vs
    # 3.1 / 6.7 mm, continuous 2.1 / 3.6 vs 2.2 / 3.6; toy 26.3 both; snake 22.9 / 60.9 vs 26.0 / 57.3) and
    # 5 saves 3 ms a frame.
    iterations: int | None = 5
    sinkhorn: Literal["dustbin", "balanced"] = "dustbin"  # balanced: no dustbin (for the measured comparison)
    # Residual (reliability check, warm-start re-initialisation) of the deformation-adapted template X_t as
    # well as of the rigid fit: the smaller counts. False: rigid only (the earlier behaviour).
    deformed_residual: bool = True
    # A contact whose canonical coordinate has no observed point nearer than this (a face the cameras do not
    # see on this frame) is read from the adapted template P̂_ref instead — the network's estimate of the
    # whole object, unseen parts included — with a confidence from the fit's residual. None: never (the
    # contact's nearest observed point is used, and its canonical mismatch lowers confidence).
    hidden_contact_m: float | None = 0.015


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


@dataclass(frozen=True)
class TransferResult:
    ok: bool
    reason: str
    T_world_grasp: FloatArray | None
    contacts_world_m: FloatArray | None
    confidence: float
    residual_m: float
    n_visible: int
    timings_ms: dict[str, float]
    # (2,) True for a contact read from the template's estimated pose (unseen on this frame, or the "rigid" read-out),
    # not from an observed point
    from_template: np.ndarray | None = None


class GeometricPath:
    def __init__(self, checkpoint: Checkpoint, config: TrackerConfig = TrackerConfig(), *, seed: int = 0) -> None:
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
        self.transfer = _resolve_transfer(config.transfer, checkpoint)
        # Whether the refinement starts from the last frame's (`TrackerConfig.refine_start`): once per object.
        self._refine_tracked = config.refine_start == "tracked" or (
            config.refine_start == "auto" and self.transfer == "part-rigid"
        )
        whole = config.refine
        if self.transfer == "part-rigid" and whole is not None and config.part_whole_iterations is not None:
            whole = replace(whole, iterations=config.part_whole_iterations)
        self.refiner = (
            TemplateRefiner(self.template.normalized, self.template.normals, self.template.scale_m, whole)
            if self.transfer in ("rigid", "part-rigid") and whole is not None
            else None
        )
        self.part: PartRefiner | None = None  # "part-rigid": the grasped part's refinement (once per grasp)
        # "deform": the template's deformation graph (built once per object, fitted once per grasp and then per
        # frame) and the contacts fixed in it
        self.graph = (
            DeformationGraph(self.template.points_m, self.template.normals, config.deform)
            if self.transfer == "deform"
            else None
        )
        # "deform": the contacts fixed in the template's frame, and about a round part two points on its axis after
        # them (`roll_pinch` set: the source pinch about that axis, `roll.pinch_about_axis`)
        self.anchors: Anchors | None = None
        self.roll_pinch: FloatArray | None = None
        self._T_norm_tmpl = np.linalg.inv(self.T_tmpl_norm)
        self.T_world_norm: FloatArray | None = None
        self.source: SourceGrasp | None = None
        self.rows_s: FloatArray | None = None
        self.m_s = np.zeros(0, int)  # the template points of the contacts (once per grasp)
        self.z_s: FloatArray | None = None  # the contacts' canonical coordinates (once per grasp)
        self.fits_s: list[LocalFit | None] = []  # "local-rigid": the contacts' neighbourhood fits at the source
        self.last_canonical: FloatArray | None = None  # the latest frame's Â_t P_ref (computed once per frame)
        self.last: Correspondence | None = None  # the latest frame's correspondence (for recordings)
        # The residual kept after the last heading search, when that search improved on its warm start by less than
        # `search_retry_margin_m` (None: no such search since the residual was last well under the threshold)
        self._futile_search_residual_m: float | None = None
        # "rigid", "part-rigid" starting the refinement "tracked": the last refined pose relative to that frame's
        # network pose, T_net⁻¹ T_fit (the next start is this frame's network pose times it)
        self._refined_offset: FloatArray | None = None

    # -- correspondence --------------------------------------------------------------------------------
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
            if self.cfg.deformed_residual or self.cfg.hidden_contact_m is not None:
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
        if colors_rgb is not None and self.graph is not None:  # only the "deform" read-out uses colour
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

    def reset(self) -> None:
        """Forget the warm start and the grasp (a new object or a new episode)."""
        self._futile_search_residual_m = None
        self._refined_offset = None
        self.T_world_norm, self.source, self.rows_s, self.last = None, None, None, None
        self.z_s, self.last_canonical, self.fits_s, self.part = None, None, [], None
        self.anchors = self.roll_pinch = None

    # -- grasp -------------------------------------------------------------------------------------------
    def set_grasp(
        self,
        cloud_world_m: FloatArray,
        T_world_grasp: FloatArray,
        contacts_world_m: FloatArray,
        viewpoints_world_m: FloatArray | None = None,
        colors_rgb: np.ndarray | None = None,
    ) -> Correspondence:
        """Anchor a grasp at time s: computes A_s once and keeps the contacts' assignment rows.
        ``viewpoints_world_m``, ``colors_rgb``: as for :meth:`correspond`."""
        corr, _, _ = self.correspond(cloud_world_m, viewpoints_world_m, colors_rgb)
        self.T_world_norm = corr.T_world_norm
        self._R_world_norm_s = _rotation_of(corr.T_world_norm)
        self.part = None
        if self.transfer == "part-rigid" and self.refiner is not None:
            self.part = self._grasped_part(self._rigid_pose(corr, fresh=True)[0], contacts_world_m)
        # "rigid": the source's (refined) template pose, to carry the contacts in the template's frame (refined from
        # the network's pose: the first of the grasp's track)
        self._T_norm_world_s = np.linalg.inv(self._rigid_pose(corr, fresh=True)[0])
        self.source = make_source_grasp(T_world_grasp, contacts_world_m)
        self.rows_s = contact_rows(corr.A, corr.points_m, contacts_world_m)
        self.z_s = contact_canonical(self.rows_s, self.template.points_m)
        # The template points the contacts correspond to (read from P̂_ref when a contact is unseen).
        self.m_s = transfer_contacts_canonical(self.z_s, self.template.points_m)[0]
        Z_s = canonical_coords(corr, self.template.points_m) if self.transfer in ("local-rigid", "deform") else None
        if self.transfer == "local-rigid":
            assert Z_s is not None
            # A contact without correspondence support here (None) is never transferred: confidence 0, fallback.
            self.fits_s = [self._local_fit(corr, Z_s, z) for z in self.z_s]
        elif self.graph is not None:
            assert Z_s is not None
            # The grasp's fit starts from the network's rigid estimate and the contacts are fixed in the
            # template's frame under it.
            self.graph.fit_grasp(self._T_world_tmpl(corr), _observation(corr, Z_s))
            roll = self._roll_about_tube(contacts_world_m, T_world_grasp)
            self.roll_pinch = None if roll is None else roll[0]
            self.anchors = self.graph.anchor(
                contacts_world_m if roll is None else np.concatenate([contacts_world_m, roll[1]])
            )
        return corr

    def _roll_about_tube(
        self, contacts_world_m: FloatArray, T_world_grasp: FloatArray
    ) -> tuple[FloatArray, FloatArray] | None:
        """ "deform" about a round part (`roll.py`): the source pinch about the tube's axis (2, 2) and two points on
        that axis (2, 3) for the graph to follow. None when the template fitted here is not a round tube, or the
        turn is off (`TrackerConfig.roll_round_parts`)."""
        assert self.graph is not None
        rc = self.cfg.roll_round_parts
        tube = None if rc is None else fit_tube(self.graph.deformed()[0], contacts_world_m, T_world_grasp[:3, 0], rc)
        if rc is None or tube is None:
            return None
        pinch = pinch_about_axis(contacts_world_m, tube.centre_m, tube.axis, T_world_grasp[:3, 1])
        if pinch is None:
            return None
        step = rc.axis_anchor_m * tube.axis
        return pinch, np.stack([tube.centre_m - step, tube.centre_m + step])

    def _T_world_tmpl(self, corr: Correspondence) -> FloatArray:
        """The network's rigid estimate of the template's pose (template frame → world): the similarity's scale is
        the template's own, divided out."""
        T = corr.T_world_norm @ self._T_norm_tmpl
        T[:3, :3] = _rotation_of(T)
        return T

    def _grasped_part(self, T_world_norm: FloatArray, contacts_world_m: FloatArray) -> PartRefiner | None:
        """The refinement of the part the contacts lie on: the template points of the geoms of the contacts'
        nearest template points under the pose ``T_world_norm``. None when that is the whole template (one
        geom) or the template has no parts (a mesh template's geoms are all -1)."""
        assert self.refiner is not None
        _, i = self.refiner.tree.query(
            transform_points(np.asarray(np.linalg.inv(T_world_norm), dtype=np.float64), contacts_world_m)
        )
        geoms = self.template.geom_ids[i]
        mask = np.isin(self.template.geom_ids, geoms)
        if (geoms < 0).any() or mask.all():
            return None
        return PartRefiner(self.refiner, mask, margin_m=self.cfg.part_margin_m, cfg=self.cfg.part_refine)

    def _rigid_pose(self, corr: Correspondence, *, fresh: bool = False) -> tuple[FloatArray, float]:
        """The template's pose for the "rigid" read-out — the network's, refined on the frame's cloud (and then
        on the grasped part for "part-rigid") — and the fit's RMS distance (m) of the observed points to the
        posed template (the network's residual when there is no refinement). The refinement starts from the
        network's pose, or (`refine_start` "tracked", unless ``fresh``) from the last refined pose carried by the
        network's motion since: T_net,t T_net,t−1⁻¹ T_fit,t−1."""
        if self.refiner is None:
            return corr.T_world_norm, corr.residual_m
        start = corr.T_world_norm
        if self._refine_tracked and not fresh and self._refined_offset is not None:
            start = corr.T_world_norm @ self._refined_offset
        fit = self.refiner.fit(start, corr.points_m)
        if self.part is not None:
            fit = self.part.fit(fit, corr.points_m)
        self._refined_offset = np.linalg.inv(corr.T_world_norm) @ fit.T_world_norm
        return fit.T_world_norm, fit.rms_m

    def _fit_confidence(self, residual_m: float) -> float:
        """Confidence in a contact placed by the template's estimated pose rather than matched to an observed
        point: it halves per `canonical_tol_m` of the pose's residual."""
        return float(0.5 ** (residual_m / self.cfg.canonical_tol_m))

    def _local_fit(self, corr: Correspondence, Z: FloatArray, z_c: FloatArray) -> LocalFit | None:
        """The contact's neighbourhood fit (see :func:`local_fit`), widening the radius once when sparse."""
        for r in (self.cfg.local_radius_m, 2 * self.cfg.local_radius_m):
            fit = local_fit(Z, corr.points_m, corr.row_mass, z_c, r)
            if fit is not None:
                return fit
        return None

    def update(
        self,
        cloud_world_m: FloatArray,
        viewpoints_world_m: FloatArray | None = None,
        colors_rgb: np.ndarray | None = None,
    ) -> TransferResult:
        """Transfer the anchored grasp to this frame's cloud (``viewpoints_world_m``, ``colors_rgb``: as for
        :meth:`correspond`). Never raises for bad clouds: the result's ``ok`` is False with the reason
        (empty/too few points, NaN, low confidence, large residual, missing viewpoints)."""
        if self.source is None or self.rows_s is None:
            raise InvalidInputError("set_grasp() must anchor a grasp before update()")
        t0 = time.perf_counter()
        try:
            corr, timing, n_vis = self.correspond(cloud_world_m, viewpoints_world_m, colors_rgb)
        except InvalidInputError as exc:
            return TransferResult(
                False, str(exc), None, None, 0.0, float("inf"), 0, {"total": 1e3 * (time.perf_counter() - t0)}
            )
        self.last = corr
        t1 = time.perf_counter()
        self.last_canonical = canonical_coords(corr, self.template.points_m)
        assert self.z_s is not None
        coverage: float | None = None  # "part-rigid": the share of the grasped part seen (`min_part_coverage`)
        grasp_contacts: FloatArray | None = None  # "deform" about a round part: the pair the grasp is rebuilt from
        if self.transfer == "local-rigid":
            fits_t = [self._local_fit(corr, self.last_canonical, z) for z in self.z_s]
            contacts, seen = transfer_contacts_local(self.fits_s, self.source.contacts_world_m, fits_t)
            # A neighbourhood that fits worse than it did at the source is deforming inside the radius, or
            # its correspondences are wrong: confidence halves per `canonical_tol_m` of extra RMS residual.
            worse = [
                0.0 if ft is None or fs is None else max(0.0, ft.rms_m - fs.rms_m)
                for fs, ft in zip(self.fits_s, fits_t, strict=True)
            ]
            cos = seen * 0.5 ** (np.asarray(worse) / self.cfg.canonical_tol_m)
            mass = 1.0
            from_template = np.zeros(len(contacts), bool)
        elif self.transfer == "deform":
            assert self.graph is not None and self.anchors is not None
            try:
                obs = _observation(corr, self.last_canonical)
                self.graph.track(obs)
                if self.graph.last_residual_m > self.cfg.reinit_residual_m:
                    # The last fit no longer explains the cloud (a lost track): start again from the network's
                    # estimate of this frame, as the warm start does for the rigid pose. (Also refitting when the
                    # fit and the network disagree by 3.5 cm, a slide, was tried: it rescued one dev episode and
                    # spoiled two, where the network had slid instead.)
                    self.graph.refit(self._T_world_tmpl(corr), obs)
                    timing["deform_refit"] = 1.0
            except InvalidInputError as exc:
                return TransferResult(False, str(exc), None, None, 0.0, corr.residual_m, n_vis, timing)
            placed = self.graph.place(self.anchors)  # the contacts, then the axis points about a round part
            contacts, ends = placed[:2], placed[2:]
            if self.roll_pinch is not None:
                grasp_contacts = roll_to_source(
                    contacts, ends.mean(axis=0), ends[1] - ends[0], self.source.T_world_grasp[:3, 1], self.roll_pinch
                )
            # Trusted as far as the fit is: the median distance of the observed points to the bent template (at the
            # last step's start: its own query, no extra one).
            cos = np.full(len(contacts), self._fit_confidence(self.graph.last_residual_m))
            mass = 1.0
            from_template = np.ones(len(contacts), bool)
        elif self.transfer in ("rigid", "part-rigid"):
            # Source contacts → template frame (source estimate) → world (this frame's estimate); trusted as
            # far as the fit is, like an unseen contact read from the adapted template.
            # The confidence is the refined fit's: the network's residual measures its soft correspondences,
            # which are a centimetre off where the refined pose is within millimetres (block fish,
            # single-change: residual 14 mm, ICP RMS 2.4 mm, contacts 1.3 mm off).
            # After a heading search the refinement starts afresh: the search's jump corrects the network's pose, it
            # is not the object's motion.
            T_world_norm, rms_m = self._rigid_pose(corr, fresh="reinitialised" in timing)
            if self.part is not None and self.cfg.min_part_coverage is not None:
                coverage = self.part.coverage(T_world_norm, corr.points_tree, self.cfg.part_coverage_radius_m)
            contacts = transform_points(T_world_norm @ self._T_norm_world_s, self.source.contacts_world_m)
            cos = np.full(len(contacts), self._fit_confidence(rms_m))
            mass = 1.0
            from_template = np.ones(len(contacts), bool)
        else:
            if self.transfer == "affinity":
                j, cos = transfer_contacts(self.rows_s, corr.A)
            else:
                j, d = transfer_contacts_canonical(self.z_s, self.last_canonical)
                cos = 0.5 ** (d / self.cfg.canonical_tol_m)
            contacts = corr.points_m[j]
            observed = np.ones(len(j), bool)
            if (
                self.transfer == "canonical"
                and self.cfg.hidden_contact_m is not None
                and corr.deformed_norm is not None
            ):
                observed = d <= self.cfg.hidden_contact_m
                # An unseen contact: where the adapted template puts it, trusted as far as the fit is.
                hidden = self.m_s[~observed]
                contacts[~observed] = transform_points(corr.T_world_norm, corr.deformed_norm[hidden])
                cos = np.where(observed, cos, self._fit_confidence(corr.residual_m))
            mass = float(np.clip(corr.row_mass[j[observed]].min(), 0, 1)) if observed.any() else 1.0
            from_template = ~observed
        t2 = time.perf_counter()
        try:
            R_rel = _rotation_of(corr.T_world_norm) @ self._R_world_norm_s.T
            T = reconstruct_grasp(
                self.source,
                contacts if grasp_contacts is None else grasp_contacts,
                R_world_rel=R_rel,
                min_separation_m=self.cfg.min_contact_separation_m,
            )
        except InvalidInputError as exc:
            return TransferResult(False, str(exc), None, contacts, 0.0, corr.residual_m, n_vis, timing, from_template)
        timing.update(
            transfer=1e3 * (t2 - t1),
            reconstruction=1e3 * (time.perf_counter() - t2),
            total=1e3 * (time.perf_counter() - t0),
        )
        confidence = float(min(cos) * mass)
        if not (np.isfinite(corr.residual_m) and np.isfinite(confidence) and np.isfinite(T).all()):
            # Never a grasp from numbers that are not numbers (every comparison below is False for NaN).
            return TransferResult(
                False, "correspondence is not finite", None, None, 0.0, float("inf"), n_vis, timing, from_template
            )
        if corr.residual_m <= self.cfg.max_residual_m:
            self.T_world_norm = corr.T_world_norm  # the pose is trusted even when a contact is not
        # The first check that fails says why the frame is not passed on; the grasp it would have given is kept.
        why = None
        if corr.residual_m > self.cfg.max_residual_m:
            why = f"correspondence residual {1e3 * corr.residual_m:.1f} mm too large"
        elif coverage is not None and self.cfg.min_part_coverage is not None and coverage < self.cfg.min_part_coverage:
            why = f"grasped part {100 * coverage:.0f} % seen (need {100 * self.cfg.min_part_coverage:.0f} %)"
        elif confidence < self.cfg.min_confidence:
            why = f"correspondence confidence {confidence:.2f} below {self.cfg.min_confidence}"
        return TransferResult(
            why is None, why or "ok", T, contacts, confidence, corr.residual_m, n_vis, timing, from_template
        )


def _resolve_transfer(mode: str, ck: Checkpoint) -> str:
    """The read-out "auto" stands for: "rigid" for a rigid object, "part-rigid" for an articulated one,
    "deform" for a deformable one — as `dualmanip corr-eval` and the benchmark measured (README,
    "Correspondence read-outs")."""
    if mode != "auto":
        return mode
    task = (ck.extra or {}).get("task")
    if not isinstance(task, str):
        return "rigid"
    from dualmanip.errors import DualManipError
    from dualmanip.sim.tasks.registry import get_task

    try:
        kind = get_task(task).catalogue().get(ck.object).kind
    except DualManipError:
        return "rigid"
    return {"rigid": "rigid", "articulated": "part-rigid"}.get(kind, "deform")


def _per_point(values: np.ndarray, cloud_world_m: FloatArray, index: np.ndarray, what: str) -> np.ndarray:
    """``values`` given one per input point (the cloud's shape), at the prepared cloud's points ``index``."""
    if values.shape != np.shape(cloud_world_m):
        raise InvalidInputError(f"{what} must be one per point {np.shape(cloud_world_m)}, got {values.shape}")
    return values[index]


def _observation(corr: Correspondence, canonical_m: FloatArray) -> Observation:
    """The frame as the deformation graph's fit takes it."""
    return Observation(corr.points_m, corr.normals_m, canonical_m, corr.row_mass, corr.chroma)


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
