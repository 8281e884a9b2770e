"""Do the semantic path's solved release poses complete the static tasks? Oracle grasp, method-side placement.

One episode of :func:`run_check`:

1. *method side* — the embedded planner's stages; masks from the shared
   :class:`~dualmanip.semantic.segmentation.OracleSegmenter`; the passive regions grounded in the first
   observation and, for a precision stage (an insertion, or a placement onto a seat shallower than 3 cm),
   grounded again from a close wrist-camera look (:func:`~dualmanip.semantic.active_perception.look_closer`);
2. *privileged* — the oracle's pick (as in :func:`dualmanip.sim.oracle.run_oracle`): it tracks the true
   object pose to grasp and lift it. This isolates the placement, which is what is measured here;
3. *method side* — the in-hand estimate ``T_tcp_object`` from the object's observed cloud relative to the
   TCP (proprioception): from the lift pose, and for a precision stage from several headings in front of
   the fixed camera (:func:`~dualmanip.semantic.active_perception.inspect_in_hand`); then the embedded
   constraints and the pose solver with the arm's IK (reachable from the current posture). Nothing here
   reads an object pose from :class:`~dualmanip.sim.tasks.base.TaskState`;
4. the shared place primitive to the solved pose (transported high enough that the object's lowest point
   clears the passive regions' tops), settle, and the task's referee.

The result also carries, for diagnosis only, how far the method's release would put the object from where
the oracle's release puts it (computed from simulator truth after the decision is made).

Run it: ``python -m dualmanip.sim.execute_check [TASK ...] [--seeds N]`` (all tasks, 15 seeds).
"""

from __future__ import annotations

import statistics
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from dualmanip.geometry import invert_T, rotation_angle_rad
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics, IKConfig
from dualmanip.robot.pick import PickPhase, PickPrimitive
from dualmanip.robot.place import PlaceConfig, PlacePhase, PlacePrimitive
from dualmanip.runtime.clock import Rates
from dualmanip.semantic.active_perception import (
    InHandView,
    PerceptionConfig,
    ground_passives,
    inspect_in_hand_steps,
    look_closer_steps,
    wants_inspection,
)
from dualmanip.semantic.anchors import build_anchors, capture_view, estimate_in_hand
from dualmanip.semantic.constraint_generation import EmbeddedConstraintGenerator
from dualmanip.semantic.embedded_planner import EmbeddedPlanner
from dualmanip.semantic.grounding import Grounding, GroundingError
from dualmanip.semantic.plan import Plan, Stage
from dualmanip.semantic.segmentation import Segmenter, prompt_for
from dualmanip.semantic.solver import SolveResult, solve_pose
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.oracle_segmenter import OracleSegmenter
from dualmanip.types import FloatArray, Observation

MIN_CLEARANCE_M = 0.12


@dataclass(frozen=True)
class CheckConfig:
    camera_hz: float = 5.0  # frames are only needed at a few moments; a low rate keeps episodes fast
    hold_s: float = 0.5  # hold still after the lift before looking at the object in hand
    settle_s: float = 1.5
    clearance_margin_m: float = 0.05
    inspect: Literal["auto", "always", "never"] = "auto"  # active perception (auto: precision stages)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)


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


def drive(env: TaskEnv, gen: Generator[RobotCommand, Observation, object], step: Callable[[object], bool]) -> object:
    """Run a command generator on ``env`` (each command through ``step``); return the generator's value."""
    try:
        cmd = next(gen)
        while True:
            step(cmd)
            cmd = gen.send(env.observation())
    except StopIteration as stop:
        return stop.value


def look_closer(
    env: TaskEnv,
    stage: Stage,
    passive: tuple[Grounding, ...],
    seg: Segmenter,
    kin: ArmKinematics,
    config: PerceptionConfig,
    step: Callable[[object], bool],
) -> tuple[Grounding, ...]:
    """:func:`look_closer_steps` driven on ``env`` (the oracle-pick check's use)."""
    dt = env.sim.rates.control_dt_s  # type: ignore[union-attr]
    gen = look_closer_steps(env.observation(), stage, passive, seg, kin, config, dt)
    return drive(env, gen, step)  # type: ignore[return-value]


def inspect_in_hand(
    env: TaskEnv,
    views: list[InHandView],
    seg: Segmenter,
    prompts: list[str],
    q_cmd: FloatArray | None,
    kin: ArmKinematics,
    config: PerceptionConfig,
    step: Callable[[object], bool],
) -> tuple[list[InHandView], FloatArray | None]:
    """:func:`inspect_in_hand_steps` driven on ``env`` (the oracle-pick check's use)."""
    dt = env.sim.rates.control_dt_s  # type: ignore[union-attr]
    gen = inspect_in_hand_steps(env.observation(), views, seg, prompts, q_cmd, kin, config, dt)
    return drive(env, gen, step)  # type: ignore[return-value]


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
    return wants_inspection(stage, passive, kind)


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
        passive = ground_passives(stage, obs, seg)
    except GroundingError as e:
        return done(False, f"grounding failed: {e}")

    precise = _wants_inspection(stage, passive, catalogue.get(stage.active.name).kind, config)
    if precise and config.perception.look_height_m > 0:
        passive = look_closer(env, stage, passive, seg, kin, config.perception, step)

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
    for _ in range(int(config.hold_s / dt)):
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
        views, q_cmd = inspect_in_hand(env, views, seg, prompts, q_cmd, kin, config.perception, step)
        obs = env.observation()
    proprio = obs.proprio
    assert proprio is not None
    try:
        active = estimate_in_hand(
            views,
            stage.active.name,
            T_world_tcp_ref=proprio.T_world_tcp,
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
        q_seed=proprio.q_rad,
    )
    # Diagnostic only (privileged, after the decision): where the oracle would have released.
    T_tcp_obj_true = invert_T(proprio.T_world_tcp) @ state.T_world(entry.root_body)
    T_oracle = task.oracle_place(state, proprio.T_world_tcp, T_tcp_obj_true)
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


if __name__ == "__main__":  # python -m dualmanip.sim.execute_check [TASK ...] [--seeds N]
    import sys

    from dualmanip.sim.tasks.registry import all_task_names

    args = sys.argv[1:]
    n = 15
    if "--seeds" in args:
        i = args.index("--seeds")
        n = int(args[i + 1])
        args = args[:i] + args[i + 2 :]
    for task_name in args or all_task_names():
        (rate,) = check_rates([task_name], range(n))
        print(rate.line(), flush=True)
        for r in rate.results:
            off = "" if r.release_offset_m is None else f" offset {1000 * r.release_offset_m:.1f} mm"
            t = ", ".join(f"{1000 * x:.0f} ms" for x in r.solve_time_s)
            print(f"    seed {r.seed}: {'ok ' if r.success else 'FAIL'} {r.reason}{off} (solve {t})", flush=True)
