"""The skeleton every baseline shares with DualManip; only the adaptation hook differs.

Per episode (a generator driven one control tick at a time, as in :mod:`dualmanip.methods.dualmanip`):

1. **Semantic path** (worker thread, charged at the declared VLM latency): the same plan, grounding and
   initial grasp as DualManip (:func:`~dualmanip.methods.semantic_job.initial_grasp`, the same seeded
   candidates), so every method starts from the same grasp.
2. **Interaction module**: the initial grasp is re-checked on the latest scene and approved by the gate;
   :meth:`BaselineMethod.begin_grasp` anchors the method's own tracking on the plan.
3. **Adaptation** (every camera frame while the arm is on its way to the grasp):
   :meth:`BaselineMethod.adapt` returns a :class:`Proposal` (a grasp with the object cloud and grounded
   region it was built on), :class:`Lost` (tracking failed) or None (nothing to update). A proposal goes
   through feasibility → gate; the approval reaches the pick primitive after the update's measured
   wall-clock time. Consecutive failures (or a failed pick) trigger a semantic re-plan after backing off
   (open, rise, home: :func:`~dualmanip.methods.back_off.back_off_steps`), and a semantic path that found
   no feasible grasp is asked again the same way — both exactly as in DualManip, within ``max_replans``. Nothing the gate did not approve is ever pursued. Trackers see every frame
   from the moment a plan is requested (:meth:`BaselineMethod.observe_frame`), so they adapt on the
   very frame the plan arrives; adapted grasps get DualManip's height floor (``min_tcp_z_m``), and
   tracked tilts below ``min_tilt_deg`` are treated as sensor noise (:func:`level_small_tilt`).
4. **Placement**: the shared in-hand estimate → constraint solve → place primitive
   (:func:`~dualmanip.methods.placement.plan_release`).

DualManip itself is not (yet) built on this class: its loop carries the grounded region through the
template and records per-update verdicts for recordings; it was left untouched to keep its behaviour
bit-for-bit. The loops differ only in the adaptation step and in one detail of the interaction module:
here the planned grasp is re-checked against the latest frame's object cloud (DualManip checks the
snapshot's object cloud against the latest scene cloud).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from dualmanip.errors import DualManipError
from dualmanip.interaction.feasibility import FeasibilityChecker, FeasibilityConfig
from dualmanip.interaction.gate import ApprovedGrasp, GraspGate
from dualmanip.methods.back_off import back_off_steps
from dualmanip.methods.perception import ObjectView, object_view, robot_geom_lut, scene_cloud
from dualmanip.methods.placement import look_steps, place_steps
from dualmanip.methods.semantic_job import SemanticResult, Snapshot, failed_job, initial_grasp, make_plan, snapshot
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.robot.pick import PickPhase, PickPrimitive
from dualmanip.runtime.async_worker import AsyncWorker
from dualmanip.runtime.latency import FEASIBILITY, Work, WorkMeter, feasibility_kind
from dualmanip.runtime.method import MethodContext, MethodStats
from dualmanip.runtime.occupancy import AdaptationRecord, OccupancyWorker
from dualmanip.semantic.planner import get_planner
from dualmanip.semantic.segmentation import prompt_for
from dualmanip.types import FloatArray, Observation

Gen = Generator[RobotCommand | None, Observation, None]
_ADAPTING = (PickPhase.PREGRASP, PickPhase.APPROACH)


def shared_feasibility() -> FeasibilityConfig:
    """DualManip's feasibility settings: every method is judged by the same checks."""
    from dualmanip.methods.dualmanip import DualManipConfig

    return getattr(DualManipConfig(), "feasibility", FeasibilityConfig())


def shared_backoff_m() -> float:
    """DualManip's back-off height before a re-plan: every method looks at the scene from the same place."""
    from dualmanip.methods.dualmanip import DualManipConfig

    return DualManipConfig().backoff_m


@dataclass(frozen=True)
class BaselineConfig:
    planner: str = "embedded"
    max_replans: int = 3
    failures_to_replan: int = 4  # consecutive lost / infeasible updates before a semantic re-plan
    region_radius_m: float = 0.01  # an observed point this close to the carried region is in the region
    min_tcp_z_m: float = 0.022  # DualManip's floor for adapted grasps: pads (38 mm) stay 3 mm above the table
    min_tilt_deg: float = 5.0  # tracked tilts below this are sensor noise (see level_small_tilt)
    backoff_m: float = field(default_factory=shared_backoff_m)  # DualManip's rise before a re-plan
    feasibility: FeasibilityConfig = field(default_factory=shared_feasibility)


class Proposal(NamedTuple):
    """An adapted grasp and what it was built on: TCP pose (4, 4, world), the object cloud (N, 3, world)
    the feasibility check sees, its grounded-region flags (N,) bool, and a confidence in [0, 1]."""

    T_world_grasp: FloatArray
    object_points_m: FloatArray
    in_region: np.ndarray
    confidence: float = 1.0


class Lost(NamedTuple):
    """This frame's tracking failed; counts towards a re-plan."""

    reason: str


Adaptation = Proposal | Lost | None
_FAILED = "failed"  # payload of a delivered update that was lost or refused


def _frame_time(obs: Observation) -> float:
    """Time (s) of the newest camera frame in ``obs`` (-1 without frames)."""
    return max((f.time_s for f in obs.frames.values()), default=-1.0)


def carry_region(region_ref_m: FloatArray, T_now_ref: FloatArray, points_m: FloatArray, radius_m: float) -> np.ndarray:
    """(N,) bool: observed ``points_m`` within ``radius_m`` of the reference region points moved by the
    tracked rigid motion ``T_now_ref`` (4, 4) — the grounded region carried without re-segmenting it."""
    if len(region_ref_m) == 0 or len(points_m) == 0:
        return np.zeros(len(points_m), bool)
    moved = region_ref_m @ T_now_ref[:3, :3].T + T_now_ref[:3, 3]
    d, _ = cKDTree(moved).query(points_m, distance_upper_bound=radius_m)
    return np.isfinite(d)


class BaselineMethod(ABC):
    """A :class:`~dualmanip.runtime.method.Method` whose subclasses supply one adaptation mechanism."""

    name: str
    #: True: every update is geometric tracking; the wall time of :meth:`adapt` is the adaptation latency
    #: (ReKep, OmniManip). False: the subclass records its own (CLEA's model calls; open loop has none).
    tracks_geometry: ClassVar[bool] = True

    def __init__(self, config: BaselineConfig = BaselineConfig()) -> None:
        self.config = config
        self._stats = MethodStats()
        self._done = False
        self._failure = ""
        self._gen: Gen | None = None
        self.events: list[tuple[float, str]] = []
        self.pursuing: ApprovedGrasp | None = None  # the grasp the pick primitive is heading for
        self.result: SemanticResult | None = None  # the plan the current grasp came from
        self.pending_snapshot: Snapshot | None = None  # the scene the latest semantic request plans on

    # -- hooks -----------------------------------------------------------------------------------------------
    @abstractmethod
    def begin_grasp(self, result: SemanticResult, obs: Observation) -> None:
        """Anchor the adaptation on a (re)planned grasp: ``result.snapshot`` holds the frames it was planned on."""

    @abstractmethod
    def adapt(self, obs: Observation) -> Adaptation:
        """One new camera frame while the arm heads for the grasp; see the module docstring."""

    def observe_frame(self, obs: Observation) -> None:  # noqa: B027 (an optional hook)
        """Each new camera frame while the semantic path is pending (trackers keep up with the scene)."""

    def replan_call_s(self) -> float | None:
        """Declared latency of a re-plan's model call (None: measured); the first plan always uses
        ``ctx.latency.vlm_call_s`` so every method starts from the same plan at the same time."""
        return self.ctx.latency.vlm_call_s

    def wants_hold(self) -> bool:
        """True to stop the arm now (until the next approved grasp arrives)."""
        return False

    def finish(self) -> None:  # noqa: B027 (an optional hook)
        """End of episode: release threads or other resources."""

    # -- Method protocol -----------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self._done

    @property
    def failure_reason(self) -> str:
        return self._failure

    @property
    def stats(self) -> MethodStats:
        return self._stats

    def reset(self, ctx: MethodContext, obs: Observation) -> None:
        self.ctx = ctx
        self._stats, self._done, self._failure, self.events = MethodStats(), False, "", []
        self.adaptations: list[AdaptationRecord] = []
        self.pursuing, self.result, self.pending_snapshot = None, None, None
        self.meter = WorkMeter()  # the work of the frame being adapted to (see _update)
        self._adapt_work: Work | None = None
        self._view: tuple[Observation, ObjectView] | None = None  # current_view()'s observation and view
        self._last_outcome = ""
        self.kin = ctx.kinematics
        self.checker = FeasibilityChecker(self.kin, self.config.feasibility)
        self.gate = GraspGate(self.checker)
        self.worker: AsyncWorker[SemanticResult] = AsyncWorker(sequenced=ctx.latency.model.sequenced)
        # A second checker with its own MjData for the worker thread (thread-safe).
        self.worker_checker = FeasibilityChecker(ArmKinematics(self.kin.model), self.config.feasibility)
        self.robot_lut = robot_geom_lut(self.kin.model)
        self.planner = get_planner(self.config.planner)
        self.rng = np.random.default_rng([ctx.seed, 11])  # the same stream as DualManip: the same initial grasp
        try:
            self.plan, self.grasp_stage, self.move_stage = make_plan(self.planner, ctx.instruction, ctx.catalogue)
        except DualManipError as exc:  # a planner that timed out, refused or answered nonsense: end, with why
            self._fail(f"planner failed: {exc}")
            self._done = True
            self.finish()
            self.worker.close()
            return
        self.entry = ctx.catalogue.get(self.grasp_stage.active.name)
        self.meter = WorkMeter(self.entry.name)
        self.object_prompt = prompt_for(self.grasp_stage.active, region=False)
        self._prev_width: float | None = None
        self._gen = self._run(obs)
        next(self._gen)

    def step(self, obs: Observation) -> RobotCommand | None:
        if self._done or self._gen is None:
            return None
        try:
            return self._gen.send(obs)
        except StopIteration:
            self._done = True
            self.finish()
            self.worker.close()
            return None

    # -- helpers for subclasses --------------------------------------------------------------------------------
    def event(self, t: float, text: str) -> None:
        self.events.append((t, text))
        self._stats.notes.append(f"{t:.2f}s {text}")

    def current_view(self, obs: Observation) -> ObjectView:
        """The active object's fused cloud on this observation (object mask only; no region segmentation),
        segmented once per observation however often it is asked for."""
        if self._view is None or self._view[0] is not obs:
            with self.meter.work("segmentation"):
                self._view = (obs, object_view(obs.frames, self.ctx.segmenter, self.object_prompt, None))
        return self._view[1]

    def rename_work(self, kind: str) -> None:
        """Name the adaptation's own work on this frame (``omnimanip.adapt-retry``: a second ICP start)."""
        if self._adapt_work is not None:
            self._adapt_work.kind = kind

    def planned_proposal(self, obs: Observation) -> Proposal:
        """The current plan's grasp, unchanged, checked against this observation's object cloud with the
        planned region carried over unmoved. (Checking the snapshot's own object cloud against a later
        scene cloud fails on depth noise alone: the later frame's object points lie a few millimetres off
        the snapshot's and count as obstacles.)"""
        assert self.result is not None
        v = self.result.snapshot.view
        pts = self.current_view(obs).points_m
        with self.meter.work("region.carry"):
            region = carry_region(v.points_m[v.in_region], np.eye(4), pts, self.config.region_radius_m)
        return Proposal(self.result.verdict.T_world_grasp, pts, region, 1.0)

    def semantic_job(self, obs: Observation, checker: FeasibilityChecker) -> Callable[[], SemanticResult]:
        """Snapshot now (segmenter on the current frames) and return the job that plans on it off the loop."""
        assert obs.proprio is not None
        rng = np.random.default_rng(self.rng.integers(2**31))
        try:
            snap = snapshot(obs, self.ctx.segmenter, self.grasp_stage, self.move_stage, self.robot_lut)
        except DualManipError as exc:  # a passive object out of view: the semantic path fails, routed as such
            return failed_job(exc)
        self.pending_snapshot = snap
        q_seed = obs.proprio.q_rad.copy()

        def job() -> SemanticResult:
            g, v, tried, rej = initial_grasp(snap, checker, q_seed, rng)
            return SemanticResult(self.plan, snap, g, v, tried, rej)

        return job

    # -- internals ---------------------------------------------------------------------------------------------
    def _fail(self, reason: str) -> None:
        self._failure = reason

    def _request_semantic(self, obs: Observation, *, replan: bool = False) -> None:
        job = self.semantic_job(obs, self.worker_checker)
        declared = self.replan_call_s() if replan else self.ctx.latency.vlm_call_s  # the first plan: shared
        self.worker.submit(job, input_time_s=obs.time_s, declared_latency_s=declared, label="semantic")

    def _back_off_and_replan(
        self, obs: Observation, q_cmd: FloatArray | None
    ) -> Generator[RobotCommand | None, Observation, tuple[SemanticResult | None, Observation]]:
        """Back off from ``q_cmd`` (None: the measured joints), then re-plan from there, holding still."""
        obs = yield from back_off_steps(
            obs, q_cmd, self.kin, rise_m=self.config.backoff_m, dt_s=self.ctx.rates.control_dt_s
        )
        assert obs.proprio is not None
        self._request_semantic(obs, replan=True)
        return (yield from self._wait_semantic(obs, RobotCommand(obs.proprio.q_rad.copy(), 0.14)))

    def _wait_semantic(
        self, obs: Observation, hold: RobotCommand | None
    ) -> Generator[RobotCommand | None, Observation, tuple[SemanticResult | None, Observation]]:
        last_frame = _frame_time(obs)
        while True:
            if _frame_time(obs) > last_frame:
                last_frame = _frame_time(obs)
                self.observe_frame(obs)
            done = self.worker.poll(obs.time_s)
            if done:
                r = done[-1]
                if r.error is not None:
                    self.event(obs.time_s, f"semantic path failed: {r.error}")
                    return None, obs
                self.event(obs.time_s, f"semantic result after {r.latency_s:.2f} s")
                self.ctx.timeline.mark("plan_ready", obs.time_s)
                return r.value, obs
            obs = yield hold

    def approve(self, p: Proposal, obs: Observation) -> tuple[ApprovedGrasp | None, str]:
        """Feasibility on the latest scene, then the gate. Malformed input is a refusal, never a crash."""
        assert obs.proprio is not None and self.result is not None
        opening = self.result.grasp.opening_m  # the planned opening: adaptation moves the grasp, not the hand
        try:
            with self.meter.work(FEASIBILITY) as w:
                verdict = self.checker.check(
                    p.T_world_grasp,
                    opening,
                    scene_points=scene_cloud(obs.frames, self.robot_lut),
                    object_points=p.object_points_m,
                    region_mask=p.in_region,
                    confidence=p.confidence,
                    q_seed=obs.proprio.q_rad,
                )
                w.kind = feasibility_kind(verdict)
        except DualManipError as exc:  # empty or NaN clouds, a non-rigid pose: refused with the reason
            return None, f"not checkable: {exc}"
        approved = self.gate.approve(p.T_world_grasp, opening, verdict, obs.time_s)
        return approved, ("feasible" if approved else "; ".join(verdict.reasons) or "refused by the gate")

    def _update(self, obs: Observation, meter: WorkMeter) -> tuple[ApprovedGrasp | str | None, bool]:
        """One frame of adaptation + feasibility + gate, its work recorded in ``meter``: the payload to
        deliver and whether the adaptation proposed a grasp (its latency is then an adaptation latency)."""
        self.meter = meter
        with meter.work(f"{self.name}.adapt") as w:
            self._adapt_work = w
            a = self.adapt(obs)
            self._adapt_work = None
        payload: ApprovedGrasp | str | None = None
        why = ""
        if isinstance(a, Proposal):
            if self.tracks_geometry and a.T_world_grasp[2, 3] < self.config.min_tcp_z_m:
                T = a.T_world_grasp.copy()
                T[2, 3] = self.config.min_tcp_z_m
                a = a._replace(T_world_grasp=T)
            approved, why = self.approve(a, obs)
            payload = approved if approved is not None else _FAILED
        elif isinstance(a, Lost):
            payload, why = _FAILED, f"lost: {a.reason}"
        if a is not None and self.tracks_geometry:
            self._stats.geometric_updates += 1
        if payload == _FAILED:
            self._stats.rejected_grasps += 1
        self._last_outcome = "approved" if isinstance(payload, ApprovedGrasp) else (why or "nothing to update")
        if payload == _FAILED and not why.startswith("lost"):
            self._last_outcome = f"refused: {why}"
        self.meter = WorkMeter(self.entry.name)
        return payload, a is not None and self.tracks_geometry and isinstance(a, Proposal | Lost)

    def _finger_speed(self, obs: Observation) -> float:
        w = obs.proprio.gripper_width_m if obs.proprio else 0.0
        prev = w if self._prev_width is None else self._prev_width
        self._prev_width = w
        return abs(w - prev) / self.ctx.rates.control_dt_s

    # -- the episode -------------------------------------------------------------------------------------------
    def _run(self, obs: Observation) -> Gen:
        obs = yield None
        self._request_semantic(obs)
        result, obs = yield from self._wait_semantic(obs, None)
        # A precision stage: a close look at the target region first (kept for the placement; it does not move).
        self.refined_passive = None
        if result is not None:
            self.refined_passive, obs = yield from look_steps(
                obs,
                self.ctx.segmenter,
                self.move_stage,
                result.snapshot.passive,
                self.kin,
                self.entry,
                self.ctx.rates.control_dt_s,
            )
        pick = PickPrimitive(self.kin)
        dt = self.ctx.rates.control_dt_s
        attempts = 0
        while True:
            if result is None:
                # The semantic path found no feasible grasp (or could not see a passive object): back off and
                # ask again, as DualManip does — the shared grasp initialisation gets the same retries.
                attempts += 1
                if attempts > self.config.max_replans:
                    self._fail("semantic path produced no feasible grasp")
                    return
                self._stats.replans += 1
                self.event(obs.time_s, "replanning: the semantic path produced no feasible grasp")
                result, obs = yield from self._back_off_and_replan(obs, None)
                continue
            self.result = result
            self.begin_grasp(result, obs)
            approved, why = self.approve(self.planned_proposal(obs), obs)
            if approved is None:
                self.event(obs.time_s, f"initial grasp rejected on the latest scene: {why}")
            else:
                self.ctx.timeline.mark("first_grasp_approved", obs.time_s, approved.T_world_grasp)
            assert obs.proprio is not None
            pick.reset(approved.T_world_grasp if approved else result.verdict.T_world_grasp, obs.proprio)
            self.pursuing = approved
            hold_cmd = RobotCommand(obs.proprio.q_rad.copy(), 0.14)
            self.meter = WorkMeter(self.entry.name)
            worker: OccupancyWorker[ApprovedGrasp | str | None] = OccupancyWorker()
            failures = 0
            # A tracker kept up with the scene while the plan was being made: adapt on this very frame.
            if not self.tracks_geometry:
                worker.skip_to(_frame_time(obs))
            replan = False
            model = self.ctx.latency.model
            while not pick.finished:
                if self.pursuing is not None and self.wants_hold():
                    self.pursuing = None
                    hold_cmd = RobotCommand(obs.proprio.q_rad.copy(), 0.14)
                holding = self.pursuing is None
                if not holding:
                    self.ctx.timeline.mark("approach_started", obs.time_s, pick.T_world_grasp)
                obs = yield (hold_cmd if holding else pick.step(obs.proprio, self._finger_speed(obs), dt))
                assert obs.proprio is not None
                frame_t = _frame_time(obs)
                for when in ("before", "after"):  # a result due now frees the worker for this frame
                    if when == "after" and pick.phase in _ADAPTING and worker.wants(frame_t):
                        meter = WorkMeter(self.entry.name)
                        payload, proposed = self._update(obs, meter)
                        job = worker.start(
                            payload, frame_s=frame_t, start_s=obs.time_s, latency_s=model.charge_s(meter)
                        )
                        lat = (job.start_s - frame_t + model.charge_s(meter.until_proposal())) if proposed else None
                        self.adaptations.append(
                            AdaptationRecord(job.frame_s, job.start_s, job.ready_s, lat, self._last_outcome)
                        )
                        if lat is not None:
                            self._stats.adaptation_latency_s.append(lat)
                    d = worker.poll(obs.time_s)
                    if d is None or d.payload is None:
                        continue
                    if isinstance(d.payload, ApprovedGrasp):
                        failures = 0
                        self.ctx.timeline.mark("first_grasp_approved", obs.time_s, d.payload.T_world_grasp)
                        if self.pursuing is None:  # held (nothing approved yet, or the method asked to stop)
                            pick.reset(d.payload.T_world_grasp, obs.proprio)
                        else:
                            pick.update_grasp(d.payload.T_world_grasp)
                        self.pursuing = d.payload
                    else:
                        failures += 1
                if failures >= self.config.failures_to_replan and pick.phase in _ADAPTING:
                    replan = True
                    break
            if pick.phase is PickPhase.DONE:
                break
            attempts += 1
            self.pursuing = None
            if attempts > self.config.max_replans:
                why = pick.failure_reason or "lost or infeasible updates"
                self._fail(f"gave up after {self.config.max_replans} replans ({why})")
                return
            self._stats.replans += 1
            why = "lost or infeasible updates" if replan else f"pick failed: {pick.failure_reason}"
            self.event(obs.time_s, f"replanning: {why}")
            # As DualManip: back off first, so the re-plan sees the object from where the first plan did.
            result, obs = yield from self._back_off_and_replan(obs, pick.q_cmd)

        yield from self._place(obs, pick)

    def _place(self, obs: Observation, pick: PickPrimitive) -> Gen:
        """Placement exactly as DualManip does it (:func:`~dualmanip.methods.placement.place_steps`)."""
        assert self.result is not None
        passive = self.refined_passive or self.result.snapshot.passive
        why, obs = yield from place_steps(
            obs,
            self.ctx.segmenter,
            self.move_stage,
            passive,
            self.kin,
            self.entry,
            pick.q_cmd,
            self.ctx.rates.control_dt_s,
            latency=self.ctx.latency.model,
        )
        if why is not None:
            self._fail(why)
            return
        self.event(obs.time_s, "placed")
