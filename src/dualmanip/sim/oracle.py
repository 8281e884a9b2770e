"""The oracle: solves a task with privileged simulator state and the shared execution backend.

It proves each task is solvable here and that its success check is right. It is *not* a method: it reads
object poses directly (through :meth:`TaskEnv.task_state`) — exactly what methods may never do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from dualmanip.geometry import invert_T
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.robot.pick import PickPhase, PickPrimitive
from dualmanip.robot.place import PlacePhase, PlacePrimitive
from dualmanip.runtime.timeline import Timeline
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.types import FloatArray


@dataclass(frozen=True)
class OracleResult:
    task: str
    setting: str
    seed: int
    success: bool
    reason: str
    sim_time_s: float


def run_oracle(
    env: TaskEnv, seed: int, *, settle_s: float = 1.5, on_step: Callable[[TaskEnv, str], None] | None = None
) -> OracleResult:
    """One oracle episode in ``env`` (rendering is not needed: pass ``EnvConfig(render=False)``).

    ``on_step(env, phase)`` is called after every control tick (for videos and recordings)."""

    def step(command: object, phase: str) -> bool:
        _, _, _, trunc, _ = env.step(command)  # type: ignore[arg-type]
        if on_step is not None:
            on_step(env, phase)
        return trunc

    env.reset(seed)
    assert env.sim is not None
    task, io = env.task, env.io
    dt = env.sim.rates.control_dt_s

    def result(ok: bool, reason: str) -> OracleResult:
        return OracleResult(task.name, env.setting, seed, ok, reason, env.sim.time_s if env.sim else 0.0)

    pick, kin = oracle_pick(env, step)
    if pick.phase is not PickPhase.DONE:
        return result(False, f"oracle pick failed: {pick.failure_reason or 'episode time limit'}")
    truncated = False
    root = task.catalogue().get(task.active_object).root_body
    place = PlacePrimitive(kin)
    place.reset(oracle_release(env, root), io.proprio(), q_cmd=pick.q_cmd)
    while not place.finished and not truncated:
        if place.phase.value in ("transport", "descend"):
            place.update_release(oracle_release(env, root))
        truncated = step(place.step(io.proprio(), dt), f"place: {place.phase.value}")
    if place.phase is not PlacePhase.DONE:
        return result(False, f"oracle place failed: {place.failure_reason or 'episode time limit'}")
    hold = None
    for _ in range(int(settle_s / dt)):
        hold = hold or io.hold()
        step(hold, "settle")
    s = env.success()
    return result(s.success, s.reason)


def oracle_pick(env: TaskEnv, step: Callable[[object, str], bool]) -> tuple[PickPrimitive, ArmKinematics]:
    """Pick the task's object in ``env`` (just reset) at the oracle's grasp, tracked with the true pose every
    tick; ``step(command, phase)`` advances one control tick and says whether the episode was truncated.
    Returns the pick (DONE when it holds the object) and the arm's kinematics."""
    assert env.sim is not None
    task, state, io = env.task, env.task_state(), env.io
    dt = env.sim.rates.control_dt_s
    kin = ArmKinematics(env.sim.model)
    pick = PickPrimitive(kin)
    T_grasp = task.oracle_grasp(state)
    pick.reset(T_grasp, io.proprio())
    timeline = Timeline()  # the oracle commits to its grasp at once: a single change is armed now
    env.attach(timeline)
    timeline.mark("first_grasp_approved", env.sim.time_s, T_grasp)
    truncated = False
    while not pick.finished and not truncated:
        pick.update_grasp(task.oracle_grasp(state))  # privileged tracking: the true pose every tick
        truncated = step(pick.step(io.proprio(), io.finger_speed_m_s(), dt), f"pick: {pick.phase.value}")
    return pick, kin


def oracle_release(env: TaskEnv, root_body: str | None = None) -> FloatArray:
    """The oracle's release pose for the object held now (its true pose in the hand); ``root_body``: the
    active object's root body, when the caller already knows it (a per-tick caller)."""
    task, state = env.task, env.task_state()
    root = root_body or task.catalogue().get(task.active_object).root_body
    T_world_tcp = env.io.proprio().T_world_tcp
    return task.oracle_place(state, T_world_tcp, invert_T(T_world_tcp) @ state.T_world(root))


def oracle_success_rate(task: str, setting: str = "static", seeds: range = range(15)) -> list[OracleResult]:
    env = TaskEnv(task, setting, EnvConfig(render=False))
    return [run_oracle(env, s) for s in seeds]
