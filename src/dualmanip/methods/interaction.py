"""The one interaction loop every method runs; only the :class:`~dualmanip.methods.adapter.Adapter` differs.

Per episode (a generator driven one control tick at a time by :func:`~dualmanip.runtime.episode.run_episode`):

1. **Semantic path** (the semantic worker, charged at the declared VLM latency): plan the stages, ground
   the passive regions, initialise the grasp inside the grounded region (antipodal sampler + feasibility),
   with the same seeded candidates for every method, so every method starts from the same grasp.
2. **Plan arrival**: the adapter anchors on the plan (:meth:`Adapter.begin`); the initial grasp is
   re-checked on the latest frame (``plan_region``: its object cloud with the grounded region segmented
   again, or carried over unmoved) and approved by the gate.
3. **Adaptation** (the tracking worker, one frame at a time in simulated time, see
   :mod:`dualmanip.runtime.occupancy`): its first job on a plan is the adapter's anchoring and the plan's
   re-check; then, while the arm heads for the grasp, it takes the newest frame and runs, in order, the
   blind-frame rule (too few object points: keep the last grasp, no failure), the unchanged-scene
   re-check (the object has not moved since the last fresh approval: the pursued grasp is re-checked, not
   re-estimated), the adapter's adaptation, the height floor, the deadband (a proposal this close to the
   pursued grasp is its noise: the pursued grasp is re-checked), then feasibility and the gate. The three
   rules act on geometric adaptations (a tracking adapter's); CLEA's and open loop's frames have none. The verdict reaches the robot at ``start + latency``; the latency is the
   frame's work, charged ``measured`` or ``modelled`` (:mod:`dualmanip.runtime.latency`). Consecutive
   failures trigger a re-plan after backing off (open, rise, home); so does a failed pick.
4. **Placement**: the shared in-hand estimate → constraint solve → place primitive.

Nothing the gate did not approve is ever pursued. Settings are :class:`InteractionConfig`'s, per method
(:mod:`dualmanip.methods.registry`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator
from dataclasses import replace

import numpy as np

from dualmanip.cell import FIXED_CAMERA
from dualmanip.errors import DualManipError
from dualmanip.interaction.feasibility import FeasibilityChecker
from dualmanip.interaction.gate import ApprovedGrasp, GraspGate
from dualmanip.methods.adapter import Adapter, Proposal, carry_region
from dualmanip.methods.back_off import back_off_steps
from dualmanip.methods.holding import HoldMonitor
from dualmanip.methods.perception import ObjectView, object_view, scene_cloud, table_height
from dualmanip.methods.placement import Placement, PlaceResult, look_steps, place_steps
from dualmanip.methods.rules import InteractionConfig
from dualmanip.methods.semantic_job import (
    SemanticFailure,
    SemanticResult,
    Snapshot,
    failed_job,
    initial_grasp,
    make_plan,
    refusals,
    snapshot,
)
from dualmanip.methods.tracking_jobs import BLIND, TrackingJobs, frame_time
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.robot.pick import PickPhase, PickPrimitive
from dualmanip.robot.place import GENTLE_OPEN_SPEED_M_S
from dualmanip.robot.self_filter import SelfFilter
from dualmanip.robot.touch_down import TouchDownConfig
from dualmanip.runtime.async_worker import AsyncWorker
from dualmanip.runtime.latency import FEASIBILITY, Work, WorkMeter, feasibility_kind
from dualmanip.runtime.method import MethodContext, MethodStats
from dualmanip.runtime.occupancy import AdaptationRecord, OccupancyWorker
from dualmanip.semantic.plan import Plan
from dualmanip.semantic.segmentation import prompt_for
from dualmanip.types import FloatArray, Observation

Gen = Generator[RobotCommand | None, Observation, None]
_ADAPTING = (PickPhase.PREGRASP, PickPhase.APPROACH)
OPEN_M = 0.14


def _fixed_camera_pose(obs: Observation) -> FloatArray | None:
    """``T_world_cam`` of the fixed camera (the frame AnyGrasp's workspace is set in), if it has a frame."""
    f = obs.frames.get(FIXED_CAMERA)
    return None if f is None else f.T_world_cam


class InteractionMethod:
    """A :class:`~dualmanip.runtime.method.Method`: the shared loop around one :class:`Adapter`."""

    def __init__(self, adapter: Adapter, config: InteractionConfig = InteractionConfig()) -> None:
        self.adapter = adapter
        self.config = config
        self.name = adapter.name
        self._stats = MethodStats()
        self._done = False
        self._failure = ""
        self._gen: Gen | None = None
        self.events: list[tuple[float, str]] = []
        self.adaptations: list[AdaptationRecord] = []
        # (grasp, contacts, approved, reason) of the latest verdict, for recordings
        self.last_verdict: tuple[FloatArray, FloatArray | None, bool, str] | None = None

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

    @property
    def path(self) -> object | None:
        """The adapter's geometric path, when it has one (recordings draw its correspondences)."""
        return getattr(self.adapter, "path", None)

    def reset(self, ctx: MethodContext, obs: Observation) -> None:
        self.ctx = ctx
        self._stats, self._done, self._failure, self.events = MethodStats(), False, "", []
        self.adaptations, self.last_verdict = [], None
        self.pursuing: ApprovedGrasp | None = None  # the grasp the pick primitive is heading for
        self.result: SemanticResult | None = None  # the plan the current grasp came from
        self.pending_snapshot: Snapshot | None = None  # the scene the latest semantic request plans on
        self.model = ctx.latency.model
        self.meter = WorkMeter()  # the work of the frame being adapted to (see _update)
        self._adapt_work: Work | None = None
        self._view: tuple[Observation, ObjectView] | None = None  # current_view()'s observation and view
        self.jobs = TrackingJobs(self)  # what the tracking worker does with a frame
        self._prev_width: float | None = None
        self.kin = ctx.kinematics
        self.self_filter = SelfFilter()  # the robot's own points, from its model at the measured joints
        self._scene: tuple[Observation, FloatArray] | None = None  # scene()'s observation and cloud
        self.table_z_m = table_height(obs.frames)  # the table the robot stands on, from depth
        feasibility = replace(self.config.feasibility, table_z_m=self.table_z_m)
        self.checker = FeasibilityChecker(self.kin, feasibility)
        self.gate = GraspGate(self.checker)
        self.worker: AsyncWorker[SemanticResult] = AsyncWorker(sequenced=self.model.sequenced)
        # A second checker with its own MjData for the worker thread (thread-safe).
        self.worker_checker = FeasibilityChecker(ArmKinematics(self.kin.model), feasibility)
        self.rng = np.random.default_rng([ctx.seed, 11])  # every method: the same initial grasp
        self._plan_call_s = 0.0  # a real planner's measured call, charged to the first semantic result
        self._replanning = False
        try:
            self.planner = ctx.backends.make_planner()
            self.constraints = ctx.backends.make_constraints()
            t0 = time.perf_counter()
            self.plan, self.grasp_stage, self.move_stage = make_plan(
                self.planner, ctx.instruction, ctx.catalogue, self._images(obs)
            )
        except DualManipError as exc:  # a planner that timed out, refused or answered nonsense: end, with why
            self._fail(f"planner failed: {exc}")
            self._done = True
            self.worker.close()
            return
        if ctx.backends.real_planner:
            self._plan_call_s = time.perf_counter() - t0
            self.event(obs.time_s, f"plan from {self.planner.name} in {self._plan_call_s:.2f} s")
        self.entry = ctx.catalogue.get(self.grasp_stage.active.name)
        self.meter = WorkMeter(self.entry.name)
        self.object_prompt = prompt_for(self.grasp_stage.active, region=False)
        self.adapter.attach(self)
        self._gen = self._run(obs)
        next(self._gen)

    def step(self, obs: Observation) -> RobotCommand | None:
        if self._done or self._gen is None:
            return None
        try:
            return self._gen.send(obs)
        except StopIteration:
            self._done = True
            self.adapter.finish()
            self.worker.close()
            return None

    # -- what adapters use ---------------------------------------------------------------------------------
    def event(self, t: float, text: str) -> None:
        self.events.append((t, text))
        self._stats.notes.append(f"{t:.2f}s {text}")

    def current_view(self, obs: Observation) -> ObjectView:
        """The active object's fused cloud on this observation (object mask only; no region segmentation),
        segmented once per observation however often it is asked for, charged to the frame's work."""
        if self._view is None or self._view[0] is not obs:
            with self.meter.work(self.ctx.segmentation_kind):
                view = object_view(
                    obs.frames, self.ctx.segmenter, self.object_prompt, None, colour=self.adapter.reads_colour
                )
                self._view = (obs, view)
        return self._view[1]

    def scene(self, obs: Observation) -> FloatArray:
        """Everything the cameras see above the table, the robot filtered out: once per observation."""
        if self._scene is None or self._scene[0] is not obs:
            self._scene = (
                obs,
                scene_cloud(obs.frames, self.self_filter, obs.proprio, table_z_m=self.table_z_m),
            )
        return self._scene[1]

    def rename_work(self, kind: str) -> None:
        """Name the adapter's own work on this frame (``dualmanip.search``: a heading search)."""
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
            snap = snapshot(
                obs,
                self.ctx.segmenter,
                self.grasp_stage,
                self.move_stage,
                self.scene(obs),
                colour=self.adapter.reads_colour,
            )
        except DualManipError as exc:  # a passive object out of view: the semantic path fails, routed as such
            return failed_job(exc)
        self.pending_snapshot = snap
        q_seed = obs.proprio.q_rad.copy()

        sampler = self.ctx.backends.make_sampler(_fixed_camera_pose(obs))
        replan = self._replanning
        images = self._images(obs) if replan and self.ctx.backends.real_planner else []

        def job() -> SemanticResult:
            plan = self._replan(images) if images else self.plan
            g, v, tried, rej = initial_grasp(
                snap, checker, q_seed, rng, sampler=sampler, max_lever_m=self.config.max_grasp_lever_m
            )
            return SemanticResult(plan, snap, g, v, tried, rej)

        return job

    def _images(self, obs: Observation) -> list[np.ndarray]:
        """The RGB frames a real planner is shown (the embedded one reads no images)."""
        if not self.ctx.backends.real_planner:
            return []
        return [f.rgb for f in obs.frames.values() if f.rgb is not None]

    def _replan(self, images: list[np.ndarray]) -> Plan:
        """A semantic re-plan with a real planner asks it again, on the current images (off the loop); the
        new plan must grasp the same object, or the re-plan fails with why."""
        plan, grasp, _ = make_plan(self.planner, self.ctx.instruction, self.ctx.catalogue, images)
        if grasp.active.name != self.grasp_stage.active.name:
            raise SemanticFailure(
                f"the re-plan grasps {grasp.active.name!r}, the episode's plan {self.grasp_stage.active.name!r}"
            )
        return plan

    def approve(self, p: Proposal, obs: Observation) -> tuple[ApprovedGrasp | None, str]:
        """Feasibility on the latest scene, then the gate. Malformed input is a refusal, never a crash."""
        assert obs.proprio is not None and self.result is not None
        opening = self.result.grasp.opening_m  # the planned opening: adaptation moves the grasp, not the hand
        try:
            with self.meter.work(FEASIBILITY) as w:
                verdict = self.checker.check(
                    p.T_world_grasp,
                    opening,
                    scene_points=self.scene(obs),
                    object_points=p.object_points_m,
                    region_mask=p.in_region,
                    confidence=p.confidence,
                    q_seed=obs.proprio.q_rad,
                )
                w.kind = feasibility_kind(verdict)
        except DualManipError as exc:  # empty or NaN clouds, a non-rigid pose: refused with the reason
            self.last_verdict = (p.T_world_grasp, None, False, f"not checkable: {exc}")
            return None, f"not checkable: {exc}"
        approved = self.gate.approve(p.T_world_grasp, opening, verdict, obs.time_s)
        why = "feasible" if approved else "; ".join(verdict.reasons) or "refused by the gate"
        self.last_verdict = (p.T_world_grasp, None, approved is not None, why)
        return approved, why

    # -- internals -----------------------------------------------------------------------------------------
    def _fail(self, reason: str) -> None:
        self._failure = reason

    def _request_semantic(self, obs: Observation, *, replan: bool = False) -> None:
        self._replanning = replan
        job = self.semantic_job(obs, self.worker_checker)
        if self.ctx.backends.real_planner:  # the real calls' measured time (the first plan's was made in reset)
            declared, extra = None, (0.0 if replan else self._plan_call_s)
        else:  # the first: shared by every method
            declared, extra = (self.adapter.replan_call_s() if replan else self.ctx.latency.vlm_call_s), 0.0
        self.worker.submit(
            job, input_time_s=obs.time_s, declared_latency_s=declared, extra_latency_s=extra, label="semantic"
        )

    def _back_off_and_replan(
        self, obs: Observation, q_cmd: FloatArray | None
    ) -> Generator[RobotCommand | None, Observation, tuple[SemanticResult | None, Observation]]:
        """Back off from ``q_cmd`` (None: the measured joints), then re-plan from there, holding still."""
        obs = yield from back_off_steps(
            obs, q_cmd, self.kin, rise_m=self.config.backoff_m, dt_s=self.ctx.rates.control_dt_s
        )
        assert obs.proprio is not None
        self._request_semantic(obs, replan=True)
        return (yield from self._wait_semantic(obs, RobotCommand(obs.proprio.q_rad.copy(), OPEN_M)))

    def _wait_semantic(
        self, obs: Observation, hold: RobotCommand | None
    ) -> Generator[RobotCommand | None, Observation, tuple[SemanticResult | None, Observation]]:
        last_frame = frame_time(obs)
        while True:
            if frame_time(obs) > last_frame:
                last_frame = frame_time(obs)
                self.adapter.observe(obs)
            done = self.worker.poll(obs.time_s)
            if done:
                r = done[-1]
                for check in refusals(r.error, r.value):  # which checks refused its candidates, for the report
                    self._stats.grasp_refusals[check] = self._stats.grasp_refusals.get(check, 0) + 1
                if r.error is not None:
                    self.event(obs.time_s, f"semantic path failed: {r.error}")
                    return None, obs
                self.event(obs.time_s, f"semantic result after {r.latency_s:.2f} s")
                self.ctx.timeline.mark("plan_ready", obs.time_s)
                return r.value, obs
            obs = yield hold

    def _finger_speed(self, obs: Observation) -> float:
        w = obs.proprio.gripper_width_m if obs.proprio else 0.0
        prev = w if self._prev_width is None else self._prev_width
        self._prev_width = w
        return abs(w - prev) / self.ctx.rates.control_dt_s

    # -- the episode ---------------------------------------------------------------------------------------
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
        pick = PickPrimitive(self.kin, detector=self.config.grasp_detector)
        dt = self.ctx.rates.control_dt_s
        attempts = 0
        while True:
            if result is None:
                # The semantic path found no feasible grasp (or could not see a passive object): back off and
                # ask again — every method's grasp initialisation gets the same retries.
                attempts += 1
                if attempts > self.config.max_replans:
                    self._fail("semantic path produced no feasible grasp")
                    return
                self._stats.replans += 1
                self.event(obs.time_s, "replanning: the semantic path produced no feasible grasp")
                result, obs = yield from self._back_off_and_replan(obs, None)
                continue
            self.result = result
            assert obs.proprio is not None
            pick.reset(result.verdict.T_world_grasp, obs.proprio)
            self.pursuing = None  # held until the plan's re-check on the latest frame is delivered
            hold_cmd = RobotCommand(obs.proprio.q_rad.copy(), OPEN_M)
            worker: OccupancyWorker[ApprovedGrasp | str | None] = OccupancyWorker()
            self.jobs.plan_check(worker, result, obs)
            failures = 0
            replan = False
            while not pick.finished:
                assert obs.proprio is not None
                if self.pursuing is not None and self.adapter.wants_hold():
                    self.pursuing = None
                    hold_cmd = RobotCommand(obs.proprio.q_rad.copy(), OPEN_M)
                if self.pursuing is not None:
                    self.ctx.timeline.mark("approach_started", obs.time_s, pick.T_world_grasp)
                    cmd = pick.step(obs.proprio, self._finger_speed(obs), dt)
                else:
                    cmd = hold_cmd
                obs = yield cmd
                assert obs.proprio is not None
                frame_t = frame_time(obs)
                for when in ("before", "after"):  # a result due now frees the worker for this frame
                    if when == "after" and pick.phase in _ADAPTING and worker.wants(frame_t):
                        self.jobs.start(worker, obs, frame_t, None if self.pursuing is None else pick.T_world_grasp)
                    job = worker.poll(obs.time_s)
                    if job is None or job.payload is None or job.payload == BLIND:
                        continue  # nothing new, or no information: keep going to the last approved grasp
                    if isinstance(job.payload, ApprovedGrasp):
                        failures = 0
                        self.ctx.timeline.mark("first_grasp_approved", obs.time_s, job.payload.T_world_grasp)
                        if self.pursuing is None:  # held (nothing approved yet, or the method asked to stop)
                            pick.reset(job.payload.T_world_grasp, obs.proprio)
                        else:
                            pick.update_grasp(job.payload.T_world_grasp)
                        self.pursuing = job.payload
                    else:
                        failures += 1
                if failures >= self.config.failures_to_replan and pick.phase in _ADAPTING:
                    replan = True
                    break
            lost = None
            if pick.phase is PickPhase.DONE:
                placed, obs = yield from self._place(obs, pick)
                if not placed.lost:
                    if placed.failure is not None:
                        self._fail(placed.failure)
                    else:
                        self.event(obs.time_s, "placed")
                    return
                lost = placed.failure
                self.ctx.timeline.mark("lost", obs.time_s)
                self.event(obs.time_s, lost or "object lost")
            attempts += 1
            self.pursuing = None
            if lost is not None:
                why = lost
            else:
                why = "lost or infeasible updates" if replan else f"pick failed: {pick.failure_reason}"
            if attempts > self.config.max_replans:
                self._fail(f"gave up after {self.config.max_replans} replans ({lost or pick.failure_reason or why})")
                return
            self._stats.replans += 1
            self.event(obs.time_s, f"replanning: {why}")
            # Back off first, so the re-plan sees the object from where the first plan did.
            result, obs = yield from self._back_off_and_replan(obs, pick.q_cmd)

    def _place(
        self, obs: Observation, pick: PickPrimitive
    ) -> Generator[RobotCommand | None, Observation, tuple[PlaceResult, Observation]]:
        """The shared placement (:func:`~dualmanip.methods.placement.place_steps`), watched for a loss."""
        assert self.result is not None
        passive = self.refined_passive or self.result.snapshot.passive
        how = Placement(
            self.ctx.segmenter,
            self.move_stage,
            passive,
            self.kin,
            self.entry,
            self.ctx.rates.control_dt_s,
            self.model,
            self.constraints,
            self.event,
            milestone=lambda name, t, T_tcp, T_obj: self.ctx.timeline.mark(name, t, np.stack([T_tcp, T_obj])),
            touch_down=TouchDownConfig() if self.config.touch_down else None,
            open_speed_m_s=GENTLE_OPEN_SPEED_M_S if self.config.gentle_release else None,
            own_up=self.config.own_up,
        )
        monitor = HoldMonitor(self.ctx.segmenter, self.object_prompt, detector=self.config.grasp_detector)
        return (yield from place_steps(obs, how, pick.q_cmd, monitor=monitor))
