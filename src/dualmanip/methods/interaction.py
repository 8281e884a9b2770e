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

from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from dualmanip.errors import DualManipError
from dualmanip.interaction.feasibility import FeasibilityChecker, FeasibilityConfig
from dualmanip.interaction.gate import ApprovedGrasp, GraspGate
from dualmanip.methods.adapter import Adapter, Lost, Proposal, carry_region
from dualmanip.methods.back_off import back_off_steps
from dualmanip.methods.holding import HoldMonitor
from dualmanip.methods.perception import ObjectView, object_view, robot_geom_lut, scene_cloud
from dualmanip.methods.placement import Placement, PlaceResult, look_steps, place_steps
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
_FAILED = "failed"  # payload of a delivered update that was lost or refused
_BLIND = "blind"  # payload of an update on a frame that hardly shows the object
OPEN_M = 0.14


def _default_feasibility() -> FeasibilityConfig:
    # A real depth cloud has a few stray points anywhere; ~10k-point scene clouds get a little more slack.
    return FeasibilityConfig(collision_tolerance_points=12, contact_region_min_fraction=0.5)


@dataclass(frozen=True)
class InteractionConfig:
    """The interaction module's settings (see the module docstring for where each acts)."""

    planner: str = "embedded"
    max_replans: int = 3
    failures_to_replan: int = 8  # consecutive lost / refused updates before a semantic re-plan (0.8 s at 10 Hz)
    region_radius_m: float = 0.01  # an observed point this close to the planned region is in the region
    min_tcp_z_m: float = 0.022  # floor for adapted grasps: pads (38 mm long) 3 mm above the table top
    min_tilt_deg: float = 5.0  # an adapted grasp's tilt below this is the tracker's noise (level_small_tilt)
    backoff_m: float = 0.15  # rise this much (gripper open) before a re-plan looks at the scene
    # The plan's grasp re-checked on the latest frame: "resegment" its grounded region there, or "carry"
    # the planned region over unmoved (points within region_radius_m of it)
    plan_region: Literal["resegment", "carry"] = "resegment"
    # Fewer object points than this on a frame (the arm hides the object from the fixed camera, the wrist
    # camera is inside its minimum range): the frame says nothing, the arm keeps to the last approved grasp
    # and the frame does not count towards a re-plan. 0: off.
    blind_points: int = 64
    # The scene has not changed since the pursued grasp was last approved from a fresh adaptation when at
    # least `unchanged_fraction` of this frame's object points lie within `unchanged_tol_m` of that frame's
    # object cloud (an occluded view is a subset of it; a moved object is not): the pursued grasp is then
    # re-checked on this frame without a new adaptation.
    unchanged: bool = True
    unchanged_tol_m: float = 0.008
    unchanged_fraction: float = 0.9
    # A proposal this close to the pursued grasp (TCP distance, rotation) is the adaptation's noise, not a
    # change of the scene: the pursued grasp is kept (and re-checked on this frame). 0: off.
    deadband_m: float = 0.012
    deadband_deg: float = 12.0
    feasibility: FeasibilityConfig = field(default_factory=_default_feasibility)


def within_deadband(T_a: FloatArray, T_b: FloatArray, dist_m: float, angle_rad: float) -> bool:
    """True when the two grasp poses (4, 4) are closer than ``dist_m`` and ``angle_rad`` apart, the 180°
    twin about the approach axis counting as the same grasp (a parallel gripper is symmetric)."""
    if np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]) >= dist_m:
        return False
    R = T_a[:3, :3].T @ T_b[:3, :3]
    flip = np.diag([-1.0, -1.0, 1.0])  # 180° about the TCP's z (approach)
    ang = [np.arccos(np.clip((np.trace(M) - 1) / 2, -1.0, 1.0)) for M in (R, flip @ R)]
    return bool(min(ang) < angle_rad)


def unchanged_since(ref_tree: cKDTree | None, points_m: FloatArray, tol_m: float, fraction: float) -> bool:
    """True when at least ``fraction`` of this frame's object points (N, 3) lie within ``tol_m`` of the
    reference frame's object cloud (``ref_tree``): the object has not moved since then. A view the arm now
    partly occludes is a subset of the reference and still counts as unchanged; a moved object does not."""
    if ref_tree is None or len(points_m) == 0:
        return False
    d, _ = ref_tree.query(points_m, distance_upper_bound=tol_m)
    return bool(np.mean(np.isfinite(d)) >= fraction)


def _frame_time(obs: Observation) -> float:
    """Time (s) of the newest camera frame in ``obs`` (-1 without frames)."""
    return max((f.time_s for f in obs.frames.values()), default=-1.0)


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
        self._ref_tree: cKDTree | None = None  # the object cloud of the last fresh approval (unchanged rule)
        self._prev_width: float | None = None
        self.kin = ctx.kinematics
        self.checker = FeasibilityChecker(self.kin, self.config.feasibility)
        self.gate = GraspGate(self.checker)
        self.worker: AsyncWorker[SemanticResult] = AsyncWorker(sequenced=self.model.sequenced)
        # A second checker with its own MjData for the worker thread (thread-safe).
        self.worker_checker = FeasibilityChecker(ArmKinematics(self.kin.model), self.config.feasibility)
        self.robot_lut = robot_geom_lut(self.kin.model)
        self.planner = get_planner(self.config.planner)
        self.rng = np.random.default_rng([ctx.seed, 11])  # every method: the same initial grasp
        try:
            self.plan, self.grasp_stage, self.move_stage = make_plan(self.planner, ctx.instruction, ctx.catalogue)
        except DualManipError as exc:  # a planner that timed out, refused or answered nonsense: end, with why
            self._fail(f"planner failed: {exc}")
            self._done = True
            self.worker.close()
            return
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
            with self.meter.work("segmentation"):
                self._view = (obs, object_view(obs.frames, self.ctx.segmenter, self.object_prompt, None))
        return self._view[1]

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
            snap = snapshot(obs, self.ctx.segmenter, self.grasp_stage, self.move_stage, self.robot_lut)
        except DualManipError as exc:  # a passive object out of view: the semantic path fails, routed as such
            return failed_job(exc)
        self.pending_snapshot = snap
        q_seed = obs.proprio.q_rad.copy()

        def job() -> SemanticResult:
            g, v, tried, rej = initial_grasp(snap, checker, q_seed, rng)
            return SemanticResult(self.plan, snap, g, v, tried, rej)

        return job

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
        job = self.semantic_job(obs, self.worker_checker)
        declared = self.adapter.replan_call_s() if replan else self.ctx.latency.vlm_call_s  # the first: shared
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
        return (yield from self._wait_semantic(obs, RobotCommand(obs.proprio.q_rad.copy(), OPEN_M)))

    def _wait_semantic(
        self, obs: Observation, hold: RobotCommand | None
    ) -> Generator[RobotCommand | None, Observation, tuple[SemanticResult | None, Observation]]:
        last_frame = _frame_time(obs)
        while True:
            if _frame_time(obs) > last_frame:
                last_frame = _frame_time(obs)
                self.adapter.observe(obs)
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

    def _check_plan(self, result: SemanticResult, obs: Observation) -> tuple[ApprovedGrasp | None, str]:
        """The plan's grasp on the latest frame (the plan is a model call old), see ``plan_region``."""
        if self.config.plan_region == "carry":
            return self.approve(self.planned_proposal(obs), obs)
        with self.meter.work("segmentation"):
            latest = object_view(
                obs.frames, self.ctx.segmenter, self.object_prompt, prompt_for(self.grasp_stage.active)
            )
        if len(latest.points_m) < 32:
            latest = result.snapshot.view
        approved, why = self.approve(
            Proposal(result.verdict.T_world_grasp, latest.points_m, latest.in_region, 1.0), obs
        )
        self._ref_tree = cKDTree(latest.points_m) if approved is not None else None
        return approved, why

    def _update(
        self, obs: Observation, meter: WorkMeter, T_pursued: FloatArray | None
    ) -> tuple[ApprovedGrasp | str | None, bool, str]:
        """One frame of the shared rules, the adaptation, feasibility and the gate (see the module
        docstring), its work recorded in ``meter``. Returns the payload to deliver (an approval,
        ``_FAILED``, ``_BLIND`` or None: nothing new), whether the adapter judged the frame (its time to
        that verdict is an adaptation latency) and the outcome for the log."""
        cfg, tracks = self.config, self.adapter.tracks_geometry
        self.meter = meter
        try:
            if tracks and T_pursued is not None and (cfg.blind_points or cfg.unchanged):
                view = self.current_view(obs)
                if len(view.points_m) < cfg.blind_points:
                    self._stats.geometric_updates += tracks
                    self.last_verdict = (np.eye(4), None, False, f"object hardly visible ({len(view.points_m)} points)")
                    return _BLIND, False, "blind"
                if cfg.unchanged:
                    with meter.work("recheck.unchanged"):
                        same = unchanged_since(
                            self._ref_tree, view.points_m, cfg.unchanged_tol_m, cfg.unchanged_fraction
                        )
                    if same:
                        self._stats.geometric_updates += tracks
                        recheck = Proposal(np.array(T_pursued, float), view.points_m, np.ones(len(view.points_m), bool))
                        return self._verdict(recheck, obs, fresh=False, judged=False, prefix="unchanged, ")
            with meter.work(f"{self.adapter.work_prefix}.adapt") as w:
                self._adapt_work = w
                a = self.adapter.adapt(obs, T_pursued)
                self._adapt_work = None
            if a is None:
                return None, False, "nothing to update"
            self._stats.geometric_updates += tracks
            if isinstance(a, Lost):
                self._stats.rejected_grasps += 1
                return _FAILED, tracks, f"lost: {a.reason}"
            if tracks and a.T_world_grasp[2, 3] < cfg.min_tcp_z_m:
                T = a.T_world_grasp.copy()
                T[2, 3] = cfg.min_tcp_z_m
                a = a._replace(T_world_grasp=T)
            fresh = True
            deadband = np.deg2rad(cfg.deadband_deg)
            if (
                tracks
                and cfg.deadband_m > 0
                and T_pursued is not None
                and within_deadband(a.T_world_grasp, T_pursued, cfg.deadband_m, deadband)
            ):
                # The scene has not changed beyond the adaptation's noise: re-check the pursued grasp itself
                # on this frame (collision, reachability, object between the pads). Its region verdict and
                # confidence are those it was approved with.
                n = len(a.object_points_m)
                a, fresh = Proposal(np.array(T_pursued, float), a.object_points_m, np.ones(n, bool)), False
            return self._verdict(a, obs, fresh=fresh, judged=tracks, prefix="")
        finally:
            self.meter = WorkMeter(self.entry.name)

    def _verdict(
        self, p: Proposal, obs: Observation, *, fresh: bool, judged: bool, prefix: str
    ) -> tuple[ApprovedGrasp | str | None, bool, str]:
        approved, why = self.approve(p, obs)
        if approved is None:
            self._stats.rejected_grasps += 1
            return _FAILED, judged, f"{prefix}refused: {why}"
        if fresh and self.config.unchanged:
            self._ref_tree = cKDTree(p.object_points_m)  # a fresh adaptation was approved on this frame
        return approved, judged, f"{prefix}approved"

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
        pick = PickPrimitive(self.kin)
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
            self._start_plan_check(worker, result, obs)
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
                frame_t = _frame_time(obs)
                for when in ("before", "after"):  # a result due now frees the worker for this frame
                    if when == "after" and pick.phase in _ADAPTING and worker.wants(frame_t):
                        self._start(worker, obs, frame_t, None if self.pursuing is None else pick.T_world_grasp)
                    job = worker.poll(obs.time_s)
                    if job is None or job.payload is None or job.payload == _BLIND:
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

    def _start_plan_check(
        self, worker: OccupancyWorker[ApprovedGrasp | str | None], result: SemanticResult, obs: Observation
    ) -> None:
        """The tracking worker's first job on a plan: the adapter anchors on it (once per grasp) and the
        plan's grasp is re-checked on the latest frame; its approval reaches the robot at start + charge."""
        frame_t = _frame_time(obs)
        meter = WorkMeter(self.entry.name)
        self.meter = meter
        try:
            with meter.work(f"{self.adapter.work_prefix}.anchor"):
                self.adapter.begin(result, obs)
            approved, why = self._check_plan(result, obs)
        finally:
            self.meter = WorkMeter(self.entry.name)
        if approved is None:
            self.event(obs.time_s, f"initial grasp rejected on the latest scene: {why}")
        job = worker.start(approved, frame_s=frame_t, start_s=obs.time_s, latency_s=self.model.charge_s(meter))
        outcome = "plan: approved" if approved is not None else f"plan: refused: {why}"
        self.adaptations.append(AdaptationRecord(job.frame_s, job.start_s, job.ready_s, None, outcome))

    def _start(
        self,
        worker: OccupancyWorker[ApprovedGrasp | str | None],
        obs: Observation,
        frame_t: float,
        T: FloatArray | None,
    ) -> None:
        """The tracking worker takes this frame: run the update now, deliver it at start + its charge."""
        meter = WorkMeter(self.entry.name)
        payload, judged, outcome = self._update(obs, meter, T)
        job = worker.start(payload, frame_s=frame_t, start_s=obs.time_s, latency_s=self.model.charge_s(meter))
        lat = (job.start_s - frame_t + self.model.charge_s(meter.until_proposal())) if judged else None
        self.adaptations.append(AdaptationRecord(job.frame_s, job.start_s, job.ready_s, lat, outcome))
        if lat is not None:
            self._stats.adaptation_latency_s.append(lat)

    def _place(
        self, obs: Observation, pick: PickPrimitive
    ) -> Generator[RobotCommand | None, Observation, tuple[PlaceResult, Observation]]:
        """The shared placement (:func:`~dualmanip.methods.placement.place_steps`), watched for a loss."""
        assert self.result is not None
        passive = self.refined_passive or self.result.snapshot.passive
        how = Placement(
            self.ctx.segmenter, self.move_stage, passive, self.kin, self.entry, self.ctx.rates.control_dt_s, self.model
        )
        monitor = HoldMonitor(self.ctx.segmenter, self.object_prompt)
        return (yield from place_steps(obs, how, pick.q_cmd, monitor=monitor))
