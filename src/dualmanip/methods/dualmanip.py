"""DualManip: the slow semantic path once (and on replan requests), the fast geometric path every frame.

Per episode:

1. **Semantic path** (worker thread, charged at the declared VLM latency): plan the stages, ground the
   passive regions, initialise the grasp inside the grounded region (antipodal sampler + feasibility).
2. **Interaction module**: the initial grasp is re-checked on the latest scene and approved by the gate;
   the geometric path is anchored on it (``A_s``, the contacts' rows — once per grasp).
3. **Geometric path** (every camera frame, charged by its measured wall-clock time): correspondence →
   transferred contacts → rebuilt grasp → feasibility → gate → the pick primitive's target. Unreliable or
   infeasible updates are never commanded; several in a row trigger an asynchronous semantic re-grounding
   while the arm holds still.
4. **Placement**: the in-hand pose is estimated from the observation; the stage's constraints are solved
   for the release pose; the shared place primitive executes it.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from dualmanip.errors import DualManipError
from dualmanip.geometric.checkpoint import default_path, load_checkpoint
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig, canonical_coords
from dualmanip.interaction.feasibility import FeasibilityChecker, FeasibilityConfig
from dualmanip.interaction.gate import ApprovedGrasp, GraspGate
from dualmanip.methods.back_off import back_off_steps
from dualmanip.methods.levelling import level_small_tilt
from dualmanip.methods.perception import object_view, robot_geom_lut, scene_cloud
from dualmanip.methods.placement import look_steps, place_steps
from dualmanip.methods.semantic_job import SemanticResult, failed_job, initial_grasp, make_plan, snapshot
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.robot.pick import PickPhase, PickPrimitive
from dualmanip.runtime.async_worker import AsyncWorker
from dualmanip.runtime.latency import FEASIBILITY, WorkMeter, feasibility_kind
from dualmanip.runtime.method import MethodContext, MethodStats
from dualmanip.runtime.occupancy import AdaptationRecord, Job, OccupancyWorker
from dualmanip.semantic.planner import get_planner
from dualmanip.semantic.segmentation import prompt_for
from dualmanip.types import FloatArray, Observation

Gen = Generator[RobotCommand | None, Observation, None]


_BLIND = object()  # a geometric update on a frame that hardly shows the object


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


@dataclass(frozen=True)
class DualManipConfig:
    planner: str = "embedded"
    max_replans: int = 3
    failures_to_replan: int = 8  # consecutive unreliable/infeasible geometric updates (0.8 s at 10 Hz)
    region_radius_m: float = 0.015  # canonical distance that keeps a point in the transferred grasp region
    min_tcp_z_m: float = 0.022  # height correction floor: pads (38 mm long) 3 mm above the table top
    backoff_m: float = 0.15  # rise this much (gripper open) before a re-plan looks at the scene
    # A rebuilt grasp this close to the one being pursued (TCP distance, rotation) is the transfer's noise,
    # not a change of the scene: the pursued grasp is kept (and re-checked on this frame). Perturbations are
    # 5-20 cm; per-frame transfer noise is ~1 cm, which would otherwise make a thin part's tight grasp jitter
    # into collisions.
    deadband_m: float = 0.012
    deadband_deg: float = 12.0
    # Fewer object points than this on a frame (the arm hides the object from the fixed camera, the wrist
    # camera is inside its minimum range): the frame says nothing, so the arm keeps to the last approved
    # grasp and the frame does not count towards a re-plan. It is logged as an update without approval.
    min_visible_points: int = 64
    # The scene has not changed since the pursued grasp was last approved from a fresh transfer when at
    # least `unchanged_fraction` of this frame's object points lie within `unchanged_tol_m` of that frame's
    # object cloud (an occluded view is a subset of it; a moved object is not): the pursued grasp is then
    # re-checked on this frame without a new correspondence (whose per-frame noise would only jitter it).
    unchanged_tol_m: float = 0.008
    unchanged_fraction: float = 0.9
    # A rebuilt grasp's tilt from the source grasp below this is the transfer's noise (as for the baselines'
    # trackers, `level_small_tilt`): only its turn about the vertical is kept.
    min_tilt_deg: float = 5.0
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    feasibility: FeasibilityConfig = field(
        # A real depth cloud has a few stray points anywhere; ~10k-point scene clouds get a little more slack.
        default_factory=lambda: FeasibilityConfig(collision_tolerance_points=12, contact_region_min_fraction=0.5)
    )


class DualManip:
    name = "dualmanip"

    def __init__(self, config: DualManipConfig = DualManipConfig()) -> None:
        self.config = config
        self._stats = MethodStats()
        self._done = False
        self._failure = ""
        self._gen: Gen | None = None
        self.events: list[tuple[float, str]] = []
        self.last_verdict: tuple[FloatArray, FloatArray | None, bool, str] | None = None  # for recordings
        self._ref_tree: cKDTree | None = None  # the object cloud of the last fresh approval (see _unchanged)

    # -- Method protocol ---------------------------------------------------------------------------------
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
        self._model = ctx.latency.model
        self.kin = ctx.kinematics
        self.checker = FeasibilityChecker(self.kin, self.config.feasibility)
        self.gate = GraspGate(self.checker)
        self.worker: AsyncWorker[SemanticResult] = AsyncWorker(sequenced=self._model.sequenced)
        self.worker_checker = FeasibilityChecker(ArmKinematics(self.kin.model), self.config.feasibility)  # own MjData
        self.robot_lut = robot_geom_lut(self.kin.model)
        self.planner = get_planner(self.config.planner)
        self.rng = np.random.default_rng([ctx.seed, 11])
        try:
            self.plan, self.grasp_stage, self.move_stage = make_plan(self.planner, ctx.instruction, ctx.catalogue)
        except DualManipError as exc:  # a planner that timed out, refused or answered nonsense: end, with why
            self._fail(f"planner failed: {exc}")
            self._done = True
            return
        entry = ctx.catalogue.get(self.grasp_stage.active.name)
        self.entry = entry
        self.path = GeometricPath(
            load_checkpoint(default_path(entry.name), expect_object=entry.name), self.config.tracker
        )
        self._gen = self._run(obs)
        next(self._gen)

    def step(self, obs: Observation) -> RobotCommand | None:
        if self._done or self._gen is None:
            return None
        try:
            return self._gen.send(obs)
        except StopIteration:
            self._done = True
            return None

    # -- helpers -------------------------------------------------------------------------------------------
    def _event(self, t: float, text: str) -> None:
        self.events.append((t, text))
        self._stats.notes.append(f"{t:.2f}s {text}")

    def _fail(self, reason: str) -> None:
        self._failure = reason

    def _declared_s(self) -> float | None:
        return self.ctx.latency.vlm_call_s  # the embedded planner stands in for a model call: charge one

    def _request_semantic(self, obs: Observation, q_seed: FloatArray) -> None:
        """Snapshot now (segmenter on the current frames), plan and initialise the grasp in the worker."""
        rng = np.random.default_rng(self.rng.integers(2**31))
        checker = self.worker_checker
        try:
            snap = snapshot(obs, self.ctx.segmenter, self.grasp_stage, self.move_stage, self.robot_lut)
        except DualManipError as exc:  # a passive object out of view: the semantic path fails, routed as such
            self.worker.submit(
                failed_job(exc), input_time_s=obs.time_s, declared_latency_s=self._declared_s(), label="semantic"
            )
            return

        def job() -> SemanticResult:
            g, v, tried, rej = initial_grasp(snap, checker, q_seed, rng)
            return SemanticResult(self.plan, snap, g, v, tried, rej)

        self.worker.submit(job, input_time_s=obs.time_s, declared_latency_s=self._declared_s(), label="semantic")

    def _wait_semantic(
        self, obs: Observation, hold: RobotCommand | None
    ) -> Generator[RobotCommand | None, Observation, tuple[SemanticResult | None, Observation]]:
        while True:
            done = self.worker.poll(obs.time_s)
            if done:
                r = done[-1]
                if r.error is not None:
                    self._event(obs.time_s, f"semantic path failed: {r.error}")
                    return None, obs
                self._event(obs.time_s, f"semantic result after {r.latency_s:.2f} s")
                self.ctx.timeline.mark("plan_ready", obs.time_s)
                return r.value, obs
            obs = yield hold

    def _approve(
        self,
        T: FloatArray,
        opening: float,
        obs: Observation,
        view_pts: FloatArray,
        in_region: np.ndarray,
        confidence: float,
        meter: WorkMeter | None = None,
    ) -> tuple[ApprovedGrasp | None, str]:
        assert obs.proprio is not None
        meter = meter if meter is not None else WorkMeter(self.entry.name)
        with meter.work(FEASIBILITY) as w:
            verdict = self.checker.check(
                T,
                opening,
                scene_points=scene_cloud(obs.frames, self.robot_lut),
                object_points=view_pts,
                region_mask=in_region,
                confidence=confidence,
                q_seed=obs.proprio.q_rad,
            )
            w.kind = feasibility_kind(verdict)
        approved = self.gate.approve(T, opening, verdict, obs.time_s)
        reason = "feasible" if approved else "; ".join(verdict.reasons) or "refused by the gate"
        self.last_verdict = (T, None, approved is not None, reason)
        return approved, reason

    # -- the episode -----------------------------------------------------------------------------------------
    def _run(self, obs: Observation) -> Gen:
        obs = yield None
        assert obs.proprio is not None
        self._request_semantic(obs, obs.proprio.q_rad)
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
                attempts += 1
                self._stats.replans += 1
                if attempts > self.config.max_replans:
                    self._fail("semantic path produced no feasible grasp")
                    return
                assert obs.proprio is not None
                obs = yield from self._back_off(obs, None)
                assert obs.proprio is not None
                self._request_semantic(obs, obs.proprio.q_rad)
                result, obs = yield from self._wait_semantic(obs, RobotCommand(obs.proprio.q_rad.copy(), 0.14))
                continue
            # Interaction module: re-check the initial grasp on the latest scene and anchor the geometric path.
            snap = result.snapshot
            src = result.verdict.T_world_grasp
            self.path.reset()
            corr = self.path.set_grasp(
                snap.view.points_m, src, result.grasp.contacts_world_m, snap.view.viewpoints_m, snap.view.colors_rgb
            )
            # The grounded region in template coordinates (once per grasp): later frames carry it through A_t.
            near = cKDTree(snap.view.points_m).query(corr.points_m)[1]
            region_ref = canonical_coords(corr, self.path.template.points_m)[snap.view.in_region[near]]
            region_tree = cKDTree(region_ref)
            opening = result.grasp.opening_m
            # Re-check on the latest frame (the plan is `latency` old): its object cloud and region mask.
            latest = object_view(
                obs.frames,
                self.ctx.segmenter,
                prompt_for(self.grasp_stage.active, region=False),
                prompt_for(self.grasp_stage.active),
            )
            if len(latest.points_m) < 32:
                latest = snap.view
            approved, why = self._approve(src, opening, obs, latest.points_m, latest.in_region, 1.0)
            if approved is None:
                self._event(obs.time_s, f"initial grasp rejected on the latest scene: {why}")
            else:
                self.ctx.timeline.mark("first_grasp_approved", obs.time_s, approved.T_world_grasp)
            self._ref_tree = cKDTree(latest.points_m) if approved is not None else None
            assert obs.proprio is not None
            pick.reset(approved.T_world_grasp if approved else src, obs.proprio)
            holding = approved is None  # nothing approved yet: hold until the geometric path approves one
            worker: OccupancyWorker[ApprovedGrasp | object | None] = OccupancyWorker()
            failures = 0
            worker.skip_to(max((f.time_s for f in obs.frames.values()), default=-1.0))
            hold_cmd = RobotCommand(obs.proprio.q_rad.copy(), 0.14)
            replan = False
            adapting = (PickPhase.PREGRASP, PickPhase.APPROACH)
            while not pick.finished:
                if not holding:
                    self.ctx.timeline.mark("approach_started", obs.time_s, pick.T_world_grasp)
                obs = yield (hold_cmd if holding else pick.step(obs.proprio, self._finger_speed(obs), dt))
                assert obs.proprio is not None
                frame_t = max((f.time_s for f in obs.frames.values()), default=-1.0)
                for when in ("before", "after"):  # a result due now frees the worker for this frame
                    if when == "after" and pick.phase in adapting and worker.wants(frame_t):
                        meter = WorkMeter(self.entry.name)
                        payload, proposed = self._geometric_update(
                            obs, opening, region_tree, None if holding else pick.T_world_grasp, meter
                        )
                        job = worker.start(
                            payload, frame_s=frame_t, start_s=obs.time_s, latency_s=self._model.charge_s(meter)
                        )
                        lat = (
                            (job.start_s - frame_t + self._model.charge_s(meter.until_proposal())) if proposed else None
                        )
                        self._record(job, lat, payload)
                    done = worker.poll(obs.time_s)
                    if done is None:
                        continue
                    job = done
                    if job.payload is _BLIND:
                        continue  # no information: keep going to the last approved grasp
                    if isinstance(job.payload, ApprovedGrasp):
                        failures = 0
                        self.ctx.timeline.mark("first_grasp_approved", obs.time_s, job.payload.T_world_grasp)
                        if holding:
                            pick.reset(job.payload.T_world_grasp, obs.proprio)
                            holding = False
                        else:
                            pick.update_grasp(job.payload.T_world_grasp)
                    else:
                        failures += 1
                if failures >= self.config.failures_to_replan and pick.phase in adapting:
                    replan = True
                    break
            if pick.phase is PickPhase.DONE:
                break
            attempts += 1
            self._stats.replans += 1
            if attempts > self.config.max_replans:
                self._fail(
                    f"gave up after {self.config.max_replans} replans ({pick.failure_reason or 'unreliable geometric updates'})"
                )
                return
            why = "unreliable/infeasible geometric updates" if replan else f"pick failed: {pick.failure_reason}"
            self._event(obs.time_s, f"replanning: {why}")
            obs = yield from self._back_off(obs, pick.q_cmd)
            assert obs.proprio is not None
            hold_now = RobotCommand(obs.proprio.q_rad.copy(), 0.14)
            self._request_semantic(obs, obs.proprio.q_rad)
            result, obs = yield from self._wait_semantic(obs, hold_now)

        # Placement (semantic path's constraint solver, local computation charged by its wall time).
        passive = self.refined_passive or result.snapshot.passive
        failure, obs = yield from place_steps(
            obs, self.ctx.segmenter, self.move_stage, passive, self.kin, self.entry, pick.q_cmd, dt, latency=self._model
        )
        if failure is not None:
            self._fail(failure)
            return
        self._event(obs.time_s, "placed")

    def _back_off(
        self, obs: Observation, q_cmd: FloatArray | None
    ) -> Generator[RobotCommand | None, Observation, Observation]:
        """Open, rise and go home before a re-plan (:func:`~dualmanip.methods.back_off.back_off_steps`)."""
        return (
            yield from back_off_steps(
                obs, q_cmd, self.kin, rise_m=self.config.backoff_m, dt_s=self.ctx.rates.control_dt_s
            )
        )

    def _finger_speed(self, obs: Observation) -> float:
        # Proprioception: the finger speed follows from successive widths; the sim I/O exposes it directly.
        w = obs.proprio.gripper_width_m if obs.proprio else 0.0
        prev = getattr(self, "_prev_width", w)
        self._prev_width = w
        return abs(w - prev) / self.ctx.rates.control_dt_s

    def _record(self, job: Job[ApprovedGrasp | object | None], latency_s: float | None, payload: object) -> None:
        """Log one tracking job (``run --json``'s ``adaptations``); a proposal's latency is the adaptation
        latency of the stats (frame arrival → proposed grasp)."""
        if payload is _BLIND:
            outcome = "blind"
        elif isinstance(payload, ApprovedGrasp):
            outcome = "approved"
        else:
            outcome = f"refused: {self.last_verdict[3] if self.last_verdict else 'no grasp'}"
        self.adaptations.append(AdaptationRecord(job.frame_s, job.start_s, job.ready_s, latency_s, outcome))
        if latency_s is not None:
            self._stats.adaptation_latency_s.append(latency_s)

    def _geometric_update(
        self,
        obs: Observation,
        opening: float,
        region_tree: cKDTree,
        T_pursued: FloatArray | None,
        meter: WorkMeter,
    ) -> tuple[ApprovedGrasp | object | None, bool]:
        """One frame of the geometric path + feasibility + gate, its work recorded in ``meter``; returns the
        approval (None: refused; ``_BLIND``: too few object points to say anything while a grasp is pursued,
        see ``min_visible_points``) and whether the geometric path proposed a grasp from a new
        correspondence. A rebuilt grasp within the deadband of ``T_pursued`` (see :class:`DualManipConfig`)
        is replaced by ``T_pursued`` itself."""
        with meter.work("segmentation"):
            view = object_view(obs.frames, self.ctx.segmenter, prompt_for(self.grasp_stage.active, region=False), None)
        if len(view.points_m) < self.config.min_visible_points and T_pursued is not None:
            self._stats.geometric_updates += 1
            self.last_verdict = (np.eye(4), None, False, f"object hardly visible ({len(view.points_m)} points)")
            return _BLIND, False
        if T_pursued is not None:
            with meter.work("dualmanip.unchanged"):
                same = unchanged_since(
                    self._ref_tree, view.points_m, self.config.unchanged_tol_m, self.config.unchanged_fraction
                )
            if same:
                self._stats.geometric_updates += 1
                approved, _ = self._approve(
                    np.array(T_pursued, float),
                    opening,
                    obs,
                    view.points_m,
                    np.ones(len(view.points_m), bool),
                    1.0,
                    meter,
                )
                if approved is None:
                    self._stats.rejected_grasps += 1
                return approved, False
        with meter.work("dualmanip.warm") as w:
            res = self.path.update(view.points_m, view.viewpoints_m, view.colors_rgb)
            if "reinitialised" in res.timings_ms:
                w.kind = "dualmanip.search"
            self._stats.geometric_updates += 1
            proposal = None
            if (
                res.ok
                and res.T_world_grasp is not None
                and self.path.last is not None
                and self.path.last_canonical is not None
            ):
                assert self.path.source is not None
                T_src = self.path.source.T_world_grasp
                T_rel = level_small_tilt(
                    res.T_world_grasp @ np.linalg.inv(T_src), T_src[:3, 3], np.deg2rad(self.config.min_tilt_deg)
                )
                T_new = T_rel @ T_src
                T_new[2, 3] = max(T_new[2, 3], self.config.min_tcp_z_m)
                confidence = res.confidence
                if T_pursued is not None and within_deadband(
                    T_new, T_pursued, self.config.deadband_m, np.deg2rad(self.config.deadband_deg)
                ):
                    # The scene has not changed beyond the transfer's noise: re-check the pursued grasp itself on
                    # this frame (collision, reachability, object between the pads). Its region verdict and its
                    # confidence are those it was approved with — they came from the correspondence, and
                    # re-deriving them from a noisier one would only add that noise.
                    T_new = np.array(T_pursued, float)
                    in_region = np.ones(len(view.points_m), bool)
                    confidence = 1.0
                else:
                    Z = self.path.last_canonical  # computed once this frame by the transfer
                    d, _ = region_tree.query(Z)
                    # The grounded region, carried through the template: no re-segmentation of the region.
                    in_region = np.zeros(len(view.points_m), bool)
                    src_idx = cKDTree(view.points_m).query(self.path.last.points_m)[1]
                    in_region[src_idx[d < self.config.region_radius_m]] = True
                proposal = (T_new, in_region, confidence)
        approved = None
        if proposal is not None:
            T_new, in_region, confidence = proposal
            approved, why = self._approve(T_new, opening, obs, view.points_m, in_region, confidence, meter)
            if approved is not None and (T_pursued is None or not np.array_equal(T_new, T_pursued)):
                self._ref_tree = cKDTree(view.points_m)  # a fresh transfer was approved on this frame
        else:
            self.last_verdict = (
                res.T_world_grasp if res.T_world_grasp is not None else np.eye(4),
                res.contacts_world_m,
                False,
                res.reason,
            )
        if approved is None:
            self._stats.rejected_grasps += 1
        return approved, True
