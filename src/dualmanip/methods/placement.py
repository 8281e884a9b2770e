"""The release pose of a move stage from what the robot sees with the object in its hand.

Method side only: the in-hand transform is estimated from the observed object cloud and the TCP pose
(proprioception); the passive regions were grounded by the semantic path; the stage's constraints are
generated and solved for the release pose with the arm's IK (see :mod:`dualmanip.semantic`).
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import NamedTuple, TypeVar

import numpy as np

from dualmanip.errors import DualManipError
from dualmanip.geometry import make_T
from dualmanip.methods.holding import HoldMonitor, ObjectLost, watched
from dualmanip.robot.compliance import ComplianceConfig
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics, IKConfig
from dualmanip.robot.place import PlaceConfig, PlacePhase, PlacePrimitive
from dualmanip.robot.touch_down import TouchDownConfig
from dualmanip.runtime.latency import MODEL_CALL, LatencyModel, WorkMeter
from dualmanip.scene import ObjectEntry
from dualmanip.semantic.active_perception import (
    PerceptionConfig,
    inspect_in_hand_steps,
    look_closer_steps,
    wants_inspection,
)
from dualmanip.semantic.anchors import AnchorSet, InHandView, build_anchors, capture_view, estimate_in_hand
from dualmanip.semantic.constraint_generation import ConstraintGenerator, EmbeddedConstraintGenerator
from dualmanip.semantic.constraints import ConstraintSet
from dualmanip.semantic.grounding import Grounding
from dualmanip.semantic.plan import Stage
from dualmanip.semantic.segmentation import Segmenter, prompt_for
from dualmanip.semantic.solver import SolveResult, solve_pose
from dualmanip.types import FloatArray, Observation

MIN_CLEARANCE_M = 0.12
T = TypeVar("T")


def in_hand_prompts(stage: Stage) -> tuple[str | None, list[str]]:
    """The held object's region prompt (None without a region) and the prompts an in-hand view segments."""
    region_prompt = prompt_for(stage.active) if stage.active.region else None
    return region_prompt, [stage.active.name] + ([region_prompt] if region_prompt else [])


def with_last_observation(
    gen: Generator[RobotCommand, Observation, T], obs: Observation
) -> Generator[RobotCommand, Observation, tuple[T, Observation]]:
    """Run a command generator and return its value together with the last observation it was sent."""
    last = obs
    try:
        cmd = next(gen)
        while True:
            last = yield cmd
            cmd = gen.send(last)
    except StopIteration as stop:
        return stop.value, last


def look_steps(
    obs: Observation,
    segmenter: Segmenter,
    stage: Stage,
    passive: tuple[Grounding, ...],
    kin: ArmKinematics,
    entry: ObjectEntry,
    dt_s: float,
) -> Generator[RobotCommand, Observation, tuple[tuple[Grounding, ...] | None, Observation]]:
    """For a precision stage, look at the target region from close above with the wrist camera before the
    grasp and ground it again (the same look the oracle-pick check takes). Returns the refined groundings
    (None: not a precision stage) and the latest observation."""
    if not wants_inspection(stage, passive, entry.kind):
        return None, obs
    gen = look_closer_steps(obs, stage, passive, segmenter, kin, PerceptionConfig(), dt_s)
    refined, last = yield from with_last_observation(gen, obs)
    return refined, last


def inspection_steps(
    obs: Observation,
    segmenter: Segmenter,
    stage: Stage,
    passive: tuple[Grounding, ...],
    kin: ArmKinematics,
    entry: ObjectEntry,
    q_cmd: FloatArray | None,
    dt_s: float,
) -> Generator[RobotCommand, Observation, tuple[list[InHandView] | None, FloatArray | None]]:
    """For a precision stage (:func:`~dualmanip.semantic.active_perception.wants_inspection`), show the held
    object to the fixed camera at several headings before the release is planned (the same inspection the
    oracle-pick check uses). Returns the views (None: not a precision stage) and the arm's joint command."""
    if obs.proprio is None or not wants_inspection(stage, passive, entry.kind):
        return None, q_cmd
    _, prompts = in_hand_prompts(stage)
    views = [capture_view(obs.frames, obs.proprio.T_world_tcp, segmenter, prompts)]
    out = yield from inspect_in_hand_steps(obs, views, segmenter, prompts, q_cmd, kin, PerceptionConfig(), dt_s)
    return out


@dataclass(frozen=True)
class ReleasePlan:
    T_world_tcp: FloatArray
    clearance_m: float
    solve: SolveResult


def plan_release(
    obs: Observation,
    segmenter: object,
    stage: Stage,
    passive: tuple[Grounding, ...],
    kin: ArmKinematics,
    entry: ObjectEntry,
    *,
    margin_m: float = 0.05,
    views: list[InHandView] | None = None,
    constraints: ConstraintGenerator | None = None,
    meter: WorkMeter | None = None,
    note: Callable[[str], None] | None = None,
    own_up: bool = False,
) -> ReleasePlan:
    """The release pose for ``stage`` from the object held now. ``views``: in-hand views already gathered
    (an inspection, see :func:`inspection_steps`); by default this observation's alone. ``constraints``:
    the generator that picks the relations (default: the embedded one); a real model's call is metered as
    one (``meter``), and when it fails the embedded generator is used instead, ``note`` told why.
    ``own_up``: a tall held object is stood on its own long axis (see :func:`build_anchors`)."""
    assert obs.proprio is not None
    region_prompt, prompts = in_hand_prompts(stage)
    if not views:
        views = [capture_view(obs.frames, obs.proprio.T_world_tcp, segmenter, prompts)]  # type: ignore[arg-type]
    active = estimate_in_hand(
        views,
        stage.active.name,
        T_world_tcp_ref=obs.proprio.T_world_tcp,
        region_prompt=region_prompt,
        region_description=stage.active.description,
        deformable=entry.kind == "deformable",
    )
    anchors = build_anchors(active, passive, own_up=own_up)
    constraint_set = _constraints(constraints, stage, anchors, meter or WorkMeter(), note)
    # Reachable from here: no random IK restarts (a folded-over posture the servo cannot follow).
    local = ArmKinematics(kin.model, IKConfig(max_restarts=0))
    res = solve_pose(
        constraint_set,
        active.T_tcp_object,
        T_world_object_ref=active.T_world_object,
        kinematics=local,
        q_seed=obs.proprio.q_rad,
    )
    if not res.ok:
        raise DualManipError(
            f"no feasible release pose (constraints satisfied: {res.satisfied}, reachable: {res.reachable})"
        )
    low = (res.T_world_object @ np.array([*anchors["active.bottom"], 1.0]))[2]
    top = max(g.top_z_m for g in passive) if passive else 0.0
    return ReleasePlan(res.T_world_tcp, max(MIN_CLEARANCE_M, top + margin_m - low), res)


def _constraints(
    generator: ConstraintGenerator | None,
    stage: Stage,
    anchors: AnchorSet,
    meter: WorkMeter,
    note: Callable[[str], None] | None,
) -> ConstraintSet:
    embedded = EmbeddedConstraintGenerator()
    if generator is None or generator.name == embedded.name:
        return embedded.generate(stage, anchors)
    try:
        with meter.work(f"{MODEL_CALL}constraints"):
            return generator.generate(stage, anchors)
    except DualManipError as exc:  # a late, refused or malformed answer: the rule-based relations instead
        if note is not None:
            note(f"{generator.name} gave no constraints ({exc}); using the embedded generator")
        return embedded.generate(stage, anchors)


class PlaceResult(NamedTuple):
    """How a placement ended: ``failure`` None when placed; ``lost`` when the object left the hand before
    the release (the interaction loop then backs off and re-plans)."""

    failure: str | None
    lost: bool = False


@dataclass(frozen=True)
class Placement:
    """What a placement needs besides the observation: the shared segmenter, the move stage and its
    grounded passive regions, the arm, the held object's catalogue entry, the control period (s) and how
    local computation is charged."""

    segmenter: Segmenter
    stage: Stage
    passive: tuple[Grounding, ...]
    kin: ArmKinematics
    entry: ObjectEntry
    dt_s: float
    latency: LatencyModel
    constraints: ConstraintGenerator | None = None  # None: the embedded generator
    note: Callable[[float, str], None] | None = None  # told (time, text) of a fallback
    # told (milestone, time, planned T_world_tcp, planned T_world_object) once each: "released" when the
    # gripper starts to open at the release, "insertion_blocked" when a compliant insertion finds its way
    # blocked (before it backs off)
    milestone: Callable[[str, float, FloatArray, FloatArray], None] | None = None
    touch_down: TouchDownConfig | None = None  # a plain placement's lowering until touch (None: none)
    open_speed_m_s: float | None = None  # the release's opening rate (None: at once)
    own_up: bool = False  # a tall held object stood on its long axis (semantic/anchors.py, shape_up)


def place_steps(
    obs: Observation, how: Placement, q_cmd: FloatArray | None, *, monitor: HoldMonitor | None = None
) -> Generator[RobotCommand | None, Observation, tuple[PlaceResult, Observation]]:
    """The placement every method shares, after a successful pick: settle, inspect the held part for a
    precision stage, plan the release (local computation, charged by ``how.latency``; the arm held
    meanwhile) and run the place primitive. Until the release, ``monitor`` watches that the object is still
    held. Returns how it ended and the last observation."""
    carry = _carry_steps(obs, how, q_cmd)
    try:
        failure, place, obs = yield from (watched(carry, monitor.check) if monitor else carry)
    except ObjectLost as lost:
        return PlaceResult(f"object lost during the carry: {lost.reason}", lost=True), lost.obs
    if place is None:
        return PlaceResult(failure), obs
    while not place.finished:  # release and retreat: the gripper opens on purpose now
        assert obs.proprio is not None
        obs = yield place.step(obs.proprio, how.dt_s)
    if place.phase is not PlacePhase.DONE:
        return PlaceResult(f"place failed: {place.failure_reason}"), obs
    return PlaceResult(None), obs


def _carry_steps(
    obs: Observation, how: Placement, q_cmd: FloatArray | None
) -> Generator[RobotCommand | None, Observation, tuple[str | None, PlacePrimitive | None, Observation]]:
    """Everything up to the release: (failure, None, obs) when no release pose was found, else (None, the
    place primitive at its release, obs)."""
    segmenter, stage, passive, kin, entry, dt_s = how.segmenter, how.stage, how.passive, how.kin, how.entry, how.dt_s
    hold = RobotCommand(q_cmd.copy(), 0.0) if q_cmd is not None else None
    for _ in range(int(0.3 / dt_s)):
        obs = yield hold
    # A precision stage: show the held part to the fixed camera at a few headings first (active perception).
    views, q_cmd = yield from inspection_steps(obs, segmenter, stage, passive, kin, entry, q_cmd, dt_s)
    if views is not None and q_cmd is not None:
        hold = RobotCommand(q_cmd.copy(), 0.0)
        for _ in range(int(0.3 / dt_s)):
            obs = yield hold
    meter = WorkMeter(entry.name)
    try:
        t = obs.time_s
        note = (lambda text: how.note(t, text)) if how.note is not None else None  # type: ignore[misc]
        with meter.work("placement.solve"):
            release = plan_release(
                obs,
                segmenter,
                stage,
                passive,
                kin,
                entry,
                views=views,
                constraints=how.constraints,
                meter=meter,
                note=note,
                own_up=how.own_up,
            )
    except Exception as exc:  # a typed grounding/solver failure ends the episode with its reason
        return f"no release pose: {exc}", None, obs
    t_ready = obs.time_s + how.latency.charge_s(meter)
    while obs.time_s < t_ready:
        obs = yield hold
    assert obs.proprio is not None
    # A precision stage (an insertion, a shallow seat) ends in a compliant insertion on the wrist's wrench.
    compliance = ComplianceConfig() if wants_inspection(stage, passive, entry.kind) else None
    touch_down = how.touch_down if compliance is None else None
    place = PlacePrimitive(
        kin,
        PlaceConfig(
            clearance_m=release.clearance_m,
            compliance=compliance,
            touch_down=touch_down,
            open_speed_m_s=how.open_speed_m_s,
        ),
    )
    place.reset(release.T_world_tcp, obs.proprio, q_cmd=q_cmd)
    reached = {PlacePhase.BACK_OFF: "insertion_blocked", PlacePhase.RELEASE: "released"}
    while not place.finished and place.phase is not PlacePhase.RELEASE:
        assert obs.proprio is not None
        before = place.phase
        obs = yield place.step(obs.proprio, dt_s)
        if place.phase is not before and place.phase in reached and how.milestone is not None:
            down = make_T(np.eye(3), np.array([0.0, 0.0, -place.lowered_m]))  # a touch-down went this far down
            T_tcp, T_obj = down @ release.T_world_tcp, down @ release.solve.T_world_object
            how.milestone(reached[place.phase], obs.time_s, T_tcp, T_obj)
        released = place.phase is not before and place.phase is PlacePhase.RELEASE
        if released and place.touch is not None and how.note is not None:  # say how far it went down
            felt = place.touch.touched_force_n
            how.note(
                obs.time_s,
                f"touched down {1e3 * place.lowered_m:.0f} mm below the planned release"
                + (f" ({felt:.1f} N taken)" if felt is not None else " (nothing felt: let go at the limit)"),
            )
    return None, place, obs
