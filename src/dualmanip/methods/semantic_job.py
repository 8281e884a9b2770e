"""The semantic path as one job: plan, ground, initialise the grasp — run off the control loop.

:func:`snapshot` is taken in the control loop (it calls the shared segmenter on the current frames, which
in simulation reads the renderer's id image); :func:`run_semantic` then runs in the worker thread on that
snapshot only, so it never races the simulation. The caller charges it
(:class:`~dualmanip.runtime.async_worker.AsyncWorker`) the declared VLM latency with the embedded planner,
and its measured time, the planner's call included, with a real one.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from dualmanip.errors import DualManipError
from dualmanip.interaction.feasibility import FeasibilityChecker, FeasibilityVerdict
from dualmanip.interaction.grasp_sampler import AntipodalSampler, GraspCandidate, GraspSampler, lever_m, rests_low
from dualmanip.methods.perception import ObjectView, object_view
from dualmanip.methods.rules import InteractionConfig
from dualmanip.scene import Catalogue
from dualmanip.semantic.grounding import Grounding, ground
from dualmanip.semantic.plan import Plan, Stage
from dualmanip.semantic.planner import Planner
from dualmanip.semantic.segmentation import Segmenter, prompt_for
from dualmanip.types import FloatArray, Observation


class SemanticFailure(DualManipError):
    """The semantic path could not produce a plan or a feasible initial grasp; the reason says why."""


class NoFeasibleGrasp(SemanticFailure):
    """Every candidate in the grounded region was refused; ``refusals`` names the check that refused each."""

    def __init__(self, message: str, refusals: tuple[str, ...]) -> None:
        super().__init__(message)
        self.refusals = refusals


@dataclass(frozen=True)
class Snapshot:
    time_s: float
    obs: Observation
    view: ObjectView
    scene_m: FloatArray
    passive: tuple[Grounding, ...]
    grasp_stage: Stage
    move_stage: Stage


@dataclass(frozen=True)
class SemanticResult:
    plan: Plan
    snapshot: Snapshot
    grasp: GraspCandidate
    verdict: FeasibilityVerdict
    candidates_tried: int
    rejections: tuple[str, ...]  # the check that refused each candidate tried before the chosen one


def refusals(error: BaseException | None, result: SemanticResult | None) -> tuple[str, ...]:
    """The check that refused each initial-grasp candidate a semantic job tried (whether or not it found one)."""
    if isinstance(error, NoFeasibleGrasp):
        return error.refusals
    return result.rejections if result is not None else ()


def failed_job(exc: BaseException) -> Callable[[], SemanticResult]:
    """A semantic job that fails with ``exc`` when run: a failure found while snapshotting (a passive object
    out of view) reaches the method the way any semantic failure does, after the call's latency."""

    def job() -> SemanticResult:
        raise exc

    return job


def make_plan(
    planner: Planner, instruction: str, catalogue: Catalogue, images: Sequence[np.ndarray] = ()
) -> tuple[Plan, Stage, Stage]:
    """The planner's plan, and its first grasp stage and the first stage that moves the grasped object."""
    plan = planner.plan(instruction, catalogue, images)
    grasp = next((s for s in plan.stages if s.action == "grasp"), None)
    move = next((s for s in plan.stages if s.action != "grasp"), None)
    if grasp is None or move is None:
        raise SemanticFailure(f"the plan has no grasp-then-move stages: {[s.action for s in plan.stages]}")
    return plan, grasp, move


def snapshot(
    obs: Observation,
    segmenter: Segmenter,
    grasp_stage: Stage,
    move_stage: Stage,
    scene_m: FloatArray,
    *,
    colour: bool = True,
) -> Snapshot:
    """The frame a plan is made on: the object's view (its points' colours when ``colour``), the passive
    objects grounded, the scene."""
    view = object_view(
        obs.frames,
        segmenter,
        prompt_for(grasp_stage.active, region=False),
        prompt_for(grasp_stage.active),
        colour=colour,
    )
    passive = tuple(
        ground(obs.frames, segmenter, prompt_for(ref), description=ref.description) for ref in move_stage.passive
    )
    return Snapshot(obs.time_s, obs, view, scene_m, passive, grasp_stage, move_stage)


def initial_grasp(
    snap: Snapshot,
    checker: FeasibilityChecker,
    q_seed: FloatArray,
    rng: np.random.Generator,
    *,
    n_candidates: int = 48,
    sampler: GraspSampler | None = None,
    max_lever_m: float | None = InteractionConfig.max_grasp_lever_m,
) -> tuple[GraspCandidate, FeasibilityVerdict, int, tuple[str, ...]]:
    """Best feasible grasp among the sampler's candidates (default: the embedded antipodal sampler) whose
    contacts lie in the grounded region. ``max_lever_m``: candidates whose pinch lies farther than this
    from the object's centre (:func:`~dualmanip.interaction.grasp_sampler.lever_m`) are tried last, after
    the region's extent grasps when no other is left (default: the interaction module's,
    :attr:`InteractionConfig.max_grasp_lever_m`; None: every candidate by its score)."""
    v = snap.view
    if len(v.points_m) < 32 or v.in_region.sum() < 8:
        raise SemanticFailure(
            f"the object or its grasp region is not visible ({len(v.points_m)} points, {int(v.in_region.sum())} in the region)"
        )
    cands = (sampler or AntipodalSampler()).sample(v.points_m, v.in_region, rng=rng, n_candidates=n_candidates)
    centre = v.points_m.mean(axis=0)  # the seen object's centroid stands in for its centre of mass
    near: list[GraspCandidate] = []
    far: list[GraspCandidate] = []
    for c in sorted(cands, key=lambda c: -c.score):
        (far if max_lever_m is not None and lever_m(c, centre) > max_lever_m else near).append(c)
    # Thin or single-sided views (a lying snake seen from above and one side; an upright card seen from one
    # side, whose only pairs are its bracket's two edges) show no balanced antipodal pair: top-down grasps
    # across the region's long axis, sized by its visible extent, come first.
    ordered = [*near, *([] if near else extent_grasps(v.points_m, v.in_region)), *far]
    reasons: list[str] = []
    refused_by: list[str] = []
    for i, c in enumerate(ordered):
        verdict = checker.check(
            c.T_world_grasp,
            c.opening_m,
            scene_points=snap.scene_m,
            object_points=v.points_m,
            region_mask=v.in_region,
            q_seed=q_seed,
        )
        if verdict.feasible:
            return c, verdict, i + 1, tuple(refused_by)
        reasons.append(verdict.reasons[0] if verdict.reasons else "infeasible")
        refused_by.append(next((k for k, ok in verdict.checks.items() if not ok), "infeasible"))
    # the most frequent reason, ties to the first met (a set's order would change with the process's hash seed)
    common = Counter(reasons).most_common(1)[0][0] if reasons else "no candidates in the region"
    raise NoFeasibleGrasp(
        f"no feasible grasp among {len(ordered)} candidates (most common: {common})", tuple(refused_by)
    )


def extent_grasps(
    points_m: FloatArray,
    in_region: np.ndarray,
    *,
    min_tcp_z_m: float = 0.022,
    clearance_m: float = 0.015,
    depth_slack_m: float = 0.002,
) -> list[GraspCandidate]:
    """Top-down grasps at the region's centre, closing across its principal horizontal axis (and at a few
    offsets along it), contacts at the region's extreme points across that axis. A region high above the
    table is grasped no deeper than its low end there (its 10th height percentile: depth noise scatters a
    few points lower; + ``depth_slack_m``): the pads close on the region (a RAM module's top edge), not on
    what lies below it. A low one (:func:`~dualmanip.interaction.grasp_sampler.rests_low`: a block seen
    from above shows its top alone) is grasped down beside it, to ``min_tcp_z_m``."""
    from dualmanip.robot.spec import ROBOTIQ_2F140

    R = points_m[in_region]
    low = rests_low(points_m, 0.0, ROBOTIQ_2F140.pad_length_m)  # min_tcp_z_m is above a table at z = 0
    c = R.mean(axis=0)
    xy = R[:, :2] - c[:2]
    evals, evecs = np.linalg.eigh(xy.T @ xy / max(len(xy), 1))
    axis = np.array([*evecs[:, 1], 0.0])  # long axis in the table plane
    across = np.array([-axis[1], axis[0], 0.0])
    out = []
    spread = float(np.sqrt(max(evals[1], 1e-8)))
    half_pad = ROBOTIQ_2F140.pad_length_m / 2  # the TCP is the pads' centre
    for k, off in enumerate((0.0, -0.5, 0.5)):
        centre = c + off * spread * axis
        slab = np.abs((R - centre) @ axis) < 0.01
        if slab.sum() < 4:
            continue
        S = R[slab]
        s = (S - centre) @ across
        lo, hi = S[np.argmin(s)], S[np.argmax(s)]
        width = float(s.max() - s.min())
        if width > 0.13 or width < 0.004:
            continue
        z = np.array([0.0, 0.0, -1.0])
        y = across
        T = np.eye(4)
        T[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
        mid = (lo + hi) / 2
        part_low_z = float(np.percentile(S[:, 2], 10)) + half_pad - depth_slack_m  # a part: no deeper than its low end
        tcp_z = min_tcp_z_m if low else max(part_low_z, min_tcp_z_m)  # a low object: down beside it
        T[:3, 3] = [mid[0], mid[1], tcp_z]
        out.append(GraspCandidate(T, np.stack([lo, hi]), min(width + 2 * clearance_m, 0.14), 0.5 - 0.1 * k))
    return out
