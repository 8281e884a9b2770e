"""Do the semantic path's solved release poses complete the static tasks? Oracle grasp, method-side placement.

One episode of :func:`run_check`:

1. *privileged* — the oracle's pick (as in :func:`dualmanip.sim.oracle.run_oracle`): it tracks the true
   object pose to grasp and lift it. This isolates the placement, which is what is measured here;
2. *method side* — everything that decides where to release: the embedded planner's stages, masks from the
   shared :class:`~dualmanip.semantic.segmentation.OracleSegmenter`, grounding of the passive regions in the
   first observation, the in-hand estimate ``T_tcp_object`` from the observed cloud once lifted (relative to
   the TCP from proprioception), the embedded constraints and the pose solver with the arm's IK. Nothing
   here reads an object pose from :class:`~dualmanip.sim.tasks.base.TaskState`;
3. the shared place primitive to the solved pose (transported high enough that the object's lowest point
   clears the passive regions' tops), settle, and the task's referee.

The result also carries, for diagnosis only, how far the method's release would put the object from where
the oracle's release puts it (computed from simulator truth after the decision is made).
"""

from __future__ import annotations

import statistics
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics, IKConfig
from dualmanip.robot.motion import CartesianServo
from dualmanip.robot.pick import PickPhase, PickPrimitive
from dualmanip.robot.place import PlaceConfig, PlacePhase, PlacePrimitive
from dualmanip.runtime.clock import Rates
from dualmanip.semantic.anchors import InHandView, build_anchors, capture_view, estimate_in_hand
from dualmanip.semantic.constraint_generation import CONTAINER_DEPTH_M, EmbeddedConstraintGenerator
from dualmanip.semantic.embedded_planner import EmbeddedPlanner
from dualmanip.semantic.grounding import Grounding, GroundingError, ground
from dualmanip.semantic.plan import Plan, Stage
from dualmanip.semantic.segmentation import OracleSegmenter, prompt_for
from dualmanip.semantic.solver import SolveResult, solve_pose
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.geometry import invert_T, make_T, rotation_angle_rad
from dualmanip.sim.robot_mjcf import WRIST_CAMERA
from dualmanip.types import FloatArray, Observation

MIN_CLEARANCE_M = 0.12


@dataclass(frozen=True)
class CheckConfig:
    camera_hz: float = 5.0  # frames are only needed at a few moments; a low rate keeps episodes fast
    inspect_hold_s: float = 0.5  # hold still before looking at the object in hand (a frame comes every 0.2 s)
    settle_s: float = 1.5
    clearance_margin_m: float = 0.05
    inspect: Literal["auto", "always", "never"] = "auto"
    inspect_aim_world_m: tuple[float, float, float] = (0.5, 0.0, 0.3)  # look from the camera towards here …
    inspect_distances_m: tuple[float, float, float] = (0.55, 0.95, 0.05)  # … at the nearest reachable of these
    inspect_yaws_deg: tuple[float, ...] = (-35.0, 35.0, 145.0, -145.0)
    inspect_move_s: float = 4.0
    look_height_m: float = 0.36  # wrist camera above the target region for precision stages (0: no look)
    look_slant_deg: float = 10.0


@dataclass(frozen=True)
class CheckResult:
    task: str
    seed: int
    success: bool
    reason: str
    solve_time_s: tuple[float, ...] = ()  # per solved stage
    satisfied: bool | None = None
    reachable: bool | None = None
    residuals: dict[str, float] = field(default_factory=dict)
    release_offset_m: float | None = None  # |method - oracle| object position at release (diagnostic)
    release_angle_rad: float | None = None


def _ground_passives(
    plan_stage: Stage, obs: Observation, seg: OracleSegmenter, cameras: tuple[str, ...] | None = None
) -> tuple[Grounding, ...]:
    frames = {n: f for n, f in obs.frames.items() if cameras is None or n in cameras}
    return tuple(ground(frames, seg, prompt_for(ref), description=ref.description) for ref in plan_stage.passive)


def _clearance(
    res: SolveResult, anchors_bottom_obj: FloatArray, passive: tuple[Grounding, ...], margin: float
) -> float:
    """How far above the release pose to transport: the object's lowest point clears every passive top."""
    low = (res.T_world_object @ np.array([*anchors_bottom_obj, 1.0]))[2]
    top = max(g.top_z_m for g in passive)
    return max(MIN_CLEARANCE_M, top + margin - low)


def _wants_inspection(stage: Stage, passive: tuple[Grounding, ...], kind: str, config: CheckConfig) -> bool:
    """Precision stages (an insertion, a placement onto a shallow seat) of a rigid object get a close look."""
    if config.inspect != "auto":
        return config.inspect == "always"
    if kind == "deformable":
        return False
    shallow = bool(passive) and passive[0].top_z_m - passive[0].base_z_m < CONTAINER_DEPTH_M
    return stage.action == "insert" or (stage.action == "place" and shallow)


def inspection_poses(
    T_world_cam: FloatArray,
    c_tcp_m: FloatArray,
    kin: ArmKinematics,
    q_now: FloatArray,
    *,
    aim_world_m: FloatArray,
    distances_m: Iterable[float],
    yaws_deg: Iterable[float],
) -> list[FloatArray]:
    """TCP poses (pointing down) that hold the object's centre ``c_tcp_m`` (TCP frame) on the ray from the
    camera towards ``aim_world_m``, at the nearest of ``distances_m`` where every heading is reachable, turned
    about the vertical by ``yaws_deg`` from facing the camera with the closing axis; ordered by the wrist
    joint so that going through them never winds it past its limit."""
    cam = T_world_cam[:3, 3]
    ray = np.asarray(aim_world_m, float) - cam
    ray /= np.linalg.norm(ray)
    toward = -ray.copy()
    toward[2] = 0.0
    toward /= np.linalg.norm(toward)
    z = np.array([0.0, 0.0, -1.0])
    for d in distances_m:
        p = cam + d * ray
        poses, q7 = [], []
        for yaw in yaws_deg:
            c, s_ = np.cos(np.deg2rad(yaw)), np.sin(np.deg2rad(yaw))
            y = np.array([c * toward[0] - s_ * toward[1], s_ * toward[0] + c * toward[1], 0.0])
            R = np.stack([np.cross(y, z), y, z], axis=1)
            T = make_T(R, p - R @ c_tcp_m)
            ik = kin.solve(T, q_now)
            if not ik.reachable:
                break
            poses.append(T)
            q7.append(float(ik.q_rad[-1]))
        else:
            order = np.argsort(q7)
            if abs(q7[order[-1]] - q_now[-1]) < abs(q7[order[0]] - q_now[-1]):
                order = order[::-1]  # start at the end nearer the wrist's current angle
            return [poses[i] for i in order]
    return []


def look_pose(
    T_tcp_cam: FloatArray, g: Grounding, height_m: float, T_world_cam_now: FloatArray, slant_deg: float
) -> FloatArray:
    """``T_world_tcp`` that puts the camera ``height_m`` straight above the region, looking down, with its
    x axis (the stereo baseline) across the region's long axis, turned ``slant_deg`` off it.

    Across, because the depth shadows tall parts cast along the baseline then fall beside the region
    instead of over its ends; slanted, so that the region's long edges cross many pixel columns and the
    across-the-edge position, quantised to a pixel in each row, averages to a fraction of one."""
    z = np.array([0.0, 0.0, -1.0])
    a = np.arctan2(g.axes_world[1, 0], g.axes_world[0, 0]) + np.pi / 2 + np.deg2rad(slant_deg)
    x = np.array([np.cos(a), np.sin(a), 0.0])
    if x @ T_world_cam_now[:3, 0] < 0:
        x = -x
    centre = g.point_world_m + np.array([0.0, 0.0, height_m])
    return make_T(np.stack([x, np.cross(z, x), z], axis=1), centre) @ invert_T(T_tcp_cam)


def _servo_to(
    env: TaskEnv,
    q: FloatArray,
    T: FloatArray,
    kin: ArmKinematics,
    timeout_s: float,
    step: Callable[[object], bool],
    width_m: float,
) -> tuple[FloatArray, bool]:
    servo = CartesianServo(kin)
    io, dt = env.io, env.sim.rates.control_dt_s  # type: ignore[union-attr]
    t_end = io.proprio().time_s + timeout_s
    while io.proprio().time_s < t_end:
        q, pe, re = servo.step(q, T, dt)
        step(RobotCommand(q.copy(), width_m))
        if pe < 0.002 and re < np.deg2rad(1.0):
            return q, True
    return q, False


def _look_closer(
    env: TaskEnv,
    stage: Stage,
    passive: tuple[Grounding, ...],
    seg: OracleSegmenter,
    kin: ArmKinematics,
    config: CheckConfig,
    step: Callable[[object], bool],
) -> tuple[Grounding, ...]:
    """Before a precision stage, look at the target region with the wrist camera from close above, and
    ground it again from that view (method side: the camera's mounting on the gripper is calibration)."""
    obs = env.observation()
    if WRIST_CAMERA not in obs.frames or obs.proprio is None:
        return passive
    T_tcp_cam = invert_T(obs.proprio.T_world_tcp) @ obs.frames[WRIST_CAMERA].T_world_cam
    open_m = env.io.proprio().gripper_width_m
    dt = env.sim.rates.control_dt_s  # type: ignore[union-attr]
    q0 = obs.proprio.q_rad.copy()
    T_back = obs.proprio.T_world_tcp
    T = look_pose(
        T_tcp_cam, passive[0], config.look_height_m, obs.frames[WRIST_CAMERA].T_world_cam, config.look_slant_deg
    )
    if not kin.solve(T, q0).reachable:
        return passive
    q, ok = _servo_to(env, q0, T, kin, config.inspect_move_s, step, open_m)
    out = passive
    if ok:
        for _ in range(int(config.inspect_hold_s / dt)):
            step(RobotCommand(q.copy(), open_m))
        try:  # the close view alone: mixing in the far one, which the arm now half hides, only adds bias
            out = (_ground_passives(stage, env.observation(), seg, cameras=(WRIST_CAMERA,))[0], *passive[1:])
        except GroundingError:
            pass
    _servo_to(env, q, T_back, kin, config.inspect_move_s, step, open_m)  # back where the pick expects it
    return out


def _inspect(
    env: TaskEnv,
    views: list[InHandView],
    seg: OracleSegmenter,
    prompts: list[str],
    q_cmd: FloatArray | None,
    kin: ArmKinematics,
    config: CheckConfig,
    step: Callable[[object], bool],
) -> tuple[list[InHandView], FloatArray | None]:
    """Show the held object to the fixed camera from several headings (method side: cameras + proprio)."""
    obs = env.observation()
    cams = [f for n, f in obs.frames.items() if n != WRIST_CAMERA]
    if not cams or q_cmd is None:
        return views, q_cmd
    try:
        coarse = estimate_in_hand(views, prompts[0])
    except GroundingError:
        return views, q_cmd
    c_tcp = coarse.T_tcp_object[:3, 3]
    dt = env.sim.rates.control_dt_s  # type: ignore[union-attr]
    out = list(views)
    q = q_cmd.copy()
    poses = inspection_poses(
        cams[0].T_world_cam,
        c_tcp,
        kin,
        q,
        aim_world_m=np.asarray(config.inspect_aim_world_m),
        distances_m=np.arange(*config.inspect_distances_m),
        yaws_deg=config.inspect_yaws_deg,
    )
    for T in poses:
        q, converged = _servo_to(env, q, T, kin, config.inspect_move_s, step, 0.0)
        if not converged:
            continue
        for _ in range(int(config.inspect_hold_s / dt)):
            step(RobotCommand(q.copy(), 0.0))
        obs = env.observation()
        assert obs.proprio is not None
        out.append(capture_view(obs.frames, obs.proprio.T_world_tcp, seg, prompts))
    return out, q


def run_check(
    env: TaskEnv, seed: int, *, config: CheckConfig = CheckConfig(), on_step: Callable[[TaskEnv], None] | None = None
) -> CheckResult:
    """One episode (see the module doc). ``env``: a static-setting :class:`TaskEnv` that renders."""
    obs, _ = env.reset(seed)
    assert env.sim is not None
    task, io, dt = env.task, env.io, env.sim.rates.control_dt_s
    state = env.task_state()  # privileged: the oracle's pick and the diagnostics only
    catalogue = task.catalogue()
    kin = ArmKinematics(env.sim.model)
    # Reachable *from here*: IK seeded with the arm's joints and no random restarts, so a solution needing the
    # arm to fold over into another posture (which the servo cannot follow) counts as unreachable.
    local_kin = ArmKinematics(env.sim.model, IKConfig(max_restarts=0))

    def done(ok: bool, reason: str, **kw: object) -> CheckResult:
        return CheckResult(task.name, seed, ok, reason, **kw)  # type: ignore[arg-type]

    def step(command: object) -> bool:
        _, _, _, trunc, _ = env.step(command)  # type: ignore[arg-type]
        if on_step is not None:
            on_step(env)
        return trunc

    # -- method: plan and ground the passive regions in the first observation --------------------------------
    seg = OracleSegmenter(env.sim.model, env.sim.data, catalogue)
    plan: Plan = EmbeddedPlanner().plan(task.instruction, catalogue)
    stage = next(s for s in plan.stages if s.action != "grasp")
    try:
        passive = _ground_passives(stage, obs, seg)
    except GroundingError as e:
        return done(False, f"grounding failed: {e}")

    precise = _wants_inspection(stage, passive, catalogue.get(stage.active.name).kind, config)
    if precise and config.look_height_m > 0:
        passive = _look_closer(env, stage, passive, seg, kin, config, step)

    # -- privileged: the oracle's pick ------------------------------------------------------------------------
    pick = PickPrimitive(kin)
    pick.reset(task.oracle_grasp(state), io.proprio())
    truncated = False
    while not pick.finished and not truncated:
        pick.update_grasp(task.oracle_grasp(state))
        truncated = step(pick.step(io.proprio(), io.finger_speed_m_s(), dt))
    if pick.phase is not PickPhase.DONE:
        return done(False, f"oracle pick failed: {pick.failure_reason or 'episode time limit'}")
    hold = pick.step(io.proprio(), io.finger_speed_m_s(), dt)
    for _ in range(int(config.inspect_hold_s / dt)):
        step(hold)

    # -- method: in-hand estimate (a close look for precision stages), constraints, solve ------------------------
    obs = env.observation()
    assert obs.proprio is not None
    entry = catalogue.get(stage.active.name)
    region_prompt = prompt_for(stage.active) if stage.active.region else None
    prompts = [stage.active.name] + ([region_prompt] if region_prompt else [])
    views = [capture_view(obs.frames, obs.proprio.T_world_tcp, seg, prompts)]
    q_cmd = pick.q_cmd
    if precise:
        views, q_cmd = _inspect(env, views, seg, prompts, q_cmd, kin, config, step)
        obs = env.observation()
        assert obs.proprio is not None
    try:
        active = estimate_in_hand(
            views,
            stage.active.name,
            T_world_tcp_ref=obs.proprio.T_world_tcp,
            region_prompt=region_prompt,
            region_description=stage.active.description,
            deformable=entry.kind == "deformable",
        )
    except GroundingError as e:
        return done(False, f"in-hand estimate failed: {e}")
    anchors = build_anchors(active, passive)
    constraints = EmbeddedConstraintGenerator().generate(stage, anchors)
    res = solve_pose(
        constraints,
        active.T_tcp_object,
        T_world_object_ref=active.T_world_object,
        kinematics=local_kin,
        q_seed=obs.proprio.q_rad,
    )
    # Diagnostic only (privileged, after the decision): where the oracle would have released.
    T_tcp_obj_true = invert_T(obs.proprio.T_world_tcp) @ state.T_world(entry.root_body)
    T_oracle = task.oracle_place(state, obs.proprio.T_world_tcp, T_tcp_obj_true)
    offset = float(np.linalg.norm((res.T_world_tcp @ T_tcp_obj_true)[:3, 3] - (T_oracle @ T_tcp_obj_true)[:3, 3]))
    angle = rotation_angle_rad(res.T_world_tcp[:3, :3], T_oracle[:3, :3])
    info = {
        "solve_time_s": (res.solve_time_s,),
        "satisfied": res.satisfied,
        "reachable": res.reachable,
        "residuals": res.residuals,
        "release_offset_m": offset,
        "release_angle_rad": angle,
    }
    if not res.ok:
        return done(False, f"no feasible release pose (satisfied={res.satisfied}, reachable={res.reachable})", **info)

    # -- shared execution: place, settle, referee ---------------------------------------------------------------
    clearance = _clearance(res, anchors["active.bottom"], passive, config.clearance_margin_m)
    place = PlacePrimitive(kin, PlaceConfig(clearance_m=clearance))
    place.reset(res.T_world_tcp, io.proprio(), q_cmd=q_cmd)
    while not place.finished and not truncated:
        truncated = step(place.step(io.proprio(), dt))
    if place.phase is not PlacePhase.DONE:
        return done(False, f"place failed: {place.failure_reason or 'episode time limit'}", **info)
    hold = io.hold()
    for _ in range(int(config.settle_s / dt)):
        step(hold)
    s = env.success()
    return done(s.success, s.reason, **info)


def check_env(task: str, config: CheckConfig = CheckConfig()) -> TaskEnv:
    """A static, rendering environment at ``config.camera_hz``."""
    return TaskEnv(task, "static", EnvConfig(rates=Rates(camera_hz=config.camera_hz)))


@dataclass(frozen=True)
class TaskRate:
    task: str
    successes: int
    trials: int
    median_solve_time_s: float
    results: tuple[CheckResult, ...]

    def line(self) -> str:
        fails = "; ".join(f"seed {r.seed}: {r.reason}" for r in self.results if not r.success)
        return f"{self.task}: {self.successes}/{self.trials}, median solve {1000 * self.median_solve_time_s:.0f} ms" + (
            f" — failures: {fails}" if fails else ""
        )


def check_rates(
    tasks: Iterable[str], seeds: Iterable[int] = range(15), config: CheckConfig = CheckConfig()
) -> list[TaskRate]:
    """:func:`run_check` over ``seeds`` for each task; per task the successes and the median solve time."""
    out = []
    for name in tasks:
        env = check_env(name, config)
        try:
            results = tuple(run_check(env, s, config=config) for s in seeds)
        finally:
            env.close()
        times = [t for r in results for t in r.solve_time_s]
        out.append(
            TaskRate(
                name, sum(r.success for r in results), len(results), statistics.median(times) if times else 0.0, results
            )
        )
    return out


if __name__ == "__main__":  # python -m dualmanip.semantic.execute_check [TASK ...] [--seeds N]
    import sys

    from dualmanip.sim.tasks.registry import all_task_names

    args = sys.argv[1:]
    n = 15
    if "--seeds" in args:
        i = args.index("--seeds")
        n = int(args[i + 1])
        args = args[:i] + args[i + 2 :]
    for rate in check_rates(args or all_task_names(), range(n)):
        print(rate.line(), flush=True)
        for r in rate.results:
            off = "" if r.release_offset_m is None else f" offset {1000 * r.release_offset_m:.1f} mm"
            print(f"    seed {r.seed}: {'ok ' if r.success else 'FAIL'} {r.reason}{off}", flush=True)
