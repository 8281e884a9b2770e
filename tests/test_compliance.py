"""The compliant insertion: on a spring-floor model (the law alone) and in the simulator (the whole primitive)."""

from __future__ import annotations

import numpy as np
import pytest

from dualmanip.geometry import invert_T
from dualmanip.robot.compliance import ComplianceConfig, CompliantInsertion, InsertStatus
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.robot.pick import PickPhase, PickPrimitive
from dualmanip.robot.place import PlaceConfig, PlacePhase, PlacePrimitive
from dualmanip.runtime.timeline import Timeline
from dualmanip.sim.env import EnvConfig, TaskEnv

DT_S = 0.01
WEIGHT_N = 13.0  # what the wrist reads with the part hanging free (world +z: the flange holds it up)


def _spring_floor(z_floor_m: float, stiffness_n_m: float = 4000.0, lag: float = 0.3):
    """A stiff arm on a floor: the TCP follows its command except where the floor stops it, and the floor's
    push is ``stiffness`` x how far the command is below it (the servo's error)."""
    state = {"z": None}

    def tcp_and_wrench(T_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z_cmd = float(T_cmd[2, 3])
        z = z_cmd if state["z"] is None else state["z"] + (1 - lag) * (z_cmd - state["z"])
        state["z"] = max(z, z_floor_m)
        push = stiffness_n_m * max(0.0, z_floor_m - z_cmd)
        T = T_cmd.copy()
        T[2, 3] = state["z"]
        return T, np.array([0.0, 0.0, WEIGHT_N - push, 0.0, 0.0, 0.0])

    return tcp_and_wrench


def _run_law(z_floor_m: float, config: ComplianceConfig = ComplianceConfig(), max_s: float = 20.0):
    T_release = np.eye(4)  # TCP axes = world axes, planned seat at z = 0
    T_cmd = T_release.copy()
    T_cmd[2, 3] = config.engage_above_m
    law = CompliantInsertion(config, T_release, T_cmd, np.array([0.0, 0.0, WEIGHT_N]), 0.0)
    world = _spring_floor(z_floor_m)
    T_tcp, wrench = world(T_cmd)
    peak_push, t = 0.0, 0.0
    while not law.finished and t < max_s:
        T_cmd = law.step(wrench, T_tcp, t, DT_S)
        T_tcp, wrench = world(T_cmd)
        peak_push = max(peak_push, WEIGHT_N - wrench[2])
        t += DT_S
    return law, T_tcp, peak_push


@pytest.mark.parametrize("z_floor_mm", [-1.0, 0.0, 1.0])
def test_law_seats_on_a_floor_at_the_planned_depth(z_floor_mm):
    law, T_tcp, peak = _run_law(z_floor_mm / 1000)
    assert law.status is InsertStatus.SEATED, law.reason
    assert abs(T_tcp[2, 3] - z_floor_mm / 1000) < 5e-4
    assert peak <= law.config.force_limit_n


def test_law_searches_then_accepts_a_seat_a_few_millimetres_high():
    law, T_tcp, peak = _run_law(0.0025)  # the plan 2.5 mm too deep: nothing deeper anywhere, so it is the seat
    assert law.status is InsertStatus.SEATED and "no deeper spot" in law.reason
    assert peak <= law.config.force_limit_n


def test_law_reports_a_blocked_insertion_without_passing_the_force_limit():
    law, _, peak = _run_law(0.012)
    assert law.status is InsertStatus.BLOCKED and "blocked 12" in law.reason
    assert peak <= law.config.force_limit_n


def test_law_goes_no_deeper_than_the_overtravel_without_a_floor():
    law, T_tcp, _ = _run_law(-1.0)
    assert law.status is InsertStatus.SEATED and "no seat felt" in law.reason
    assert T_tcp[2, 3] >= -law.config.overtravel_m - 1e-9


# -- in the simulator: the assembly tasks' slots and seat --------------------------------------------------


def _picked(task_name: str, seed: int = 0):
    env = TaskEnv(task_name, "static", EnvConfig(render=False))
    env.reset(seed)
    assert env.sim is not None
    task, state, io = env.task, env.task_state(), env.io
    kin = ArmKinematics(env.sim.model)
    pick = PickPrimitive(kin)
    T_grasp = task.oracle_grasp(state)
    pick.reset(T_grasp, io.proprio())
    timeline = Timeline()
    env.attach(timeline)
    timeline.mark("first_grasp_approved", env.sim.time_s, T_grasp)
    while not pick.finished:
        pick.update_grasp(task.oracle_grasp(state))
        env.step(pick.step(io.proprio(), io.finger_speed_m_s(), env.sim.rates.control_dt_s))
    assert pick.phase is PickPhase.DONE
    T_tcp = io.proprio().T_world_tcp
    root = task.catalogue().get(task.active_object).root_body
    T_release = task.oracle_place(state, T_tcp, invert_T(T_tcp) @ state.T_world(root))
    return env, kin, pick, T_release


def _place(env, kin, pick, T_release, config: PlaceConfig):
    io = env.io
    place = PlacePrimitive(kin, config)
    place.reset(T_release, io.proprio(), q_cmd=pick.q_cmd)
    peak = 0.0
    while not place.finished:
        env.step(place.step(io.proprio(), env.sim.rates.control_dt_s))
        if place.insertion is not None:
            peak = max(peak, place.insertion.peak_force_n)
    hold = io.hold()
    for _ in range(100):
        env.step(hold)
    return place, peak


def _offset(T_release: np.ndarray, along_m: float = 0.0, across_m: float = 0.0) -> np.ndarray:
    """The release pose moved in the TCP's axes: x along the pinched edge (along a slot), y across it."""
    T = T_release.copy()
    T[:3, 3] += along_m * T_release[:3, 0] + across_m * T_release[:3, 1]
    return T


# Offsets just past each fixture's lead-in (2 mm, the slots' clearance and chamfers absorb by themselves):
# the card 3 mm along its slot (1.5 mm clearance + 1 mm chamfer a side), the fan 2.5 mm across its seat
# (2 mm clearance a side: its edge lands on a 12 mm corner post, the fan's systematic 5.8-degree tilt).
OFF_THE_SLOT = [("gpu-insertion", 0, 0.003, 0.0), ("gpu-insertion", 1, 0.003, 0.0), ("fan-placement", 0, 0.0, 0.0025)]


@pytest.mark.parametrize(("task_name", "seed", "along_m", "across_m"), OFF_THE_SLOT)
def test_a_part_released_past_the_lead_in_is_seated_by_the_compliant_insertion_alone(
    task_name, seed, along_m, across_m
):
    env, kin, pick, T_release = _picked(task_name, seed)
    plain, _ = _place(env, kin, pick, _offset(T_release, along_m, across_m), PlaceConfig())
    assert plain.phase is PlacePhase.DONE
    assert not env.success().success  # placed by position alone, it lands on the rim or a post

    env, kin, pick, T_release = _picked(task_name, seed)
    config = PlaceConfig(compliance=ComplianceConfig())
    compliant, peak = _place(env, kin, pick, _offset(T_release, along_m, across_m), config)
    assert compliant.phase is PlacePhase.DONE and compliant.insertion is not None
    assert compliant.insertion.status is InsertStatus.SEATED
    result = env.success()
    assert result.success, result.reason
    assert peak <= ComplianceConfig().force_limit_n


def test_a_blocked_slot_stops_the_insertion_below_the_force_limit_and_backs_off():
    env, kin, pick, T_release = _picked("ram-insertion")
    sim = env.sim
    base = sim.id("geom", "pc_dimm_base")
    sim.model.geom_pos[base, 2] += 0.008  # something fills the slot: its floor level with the rails
    place, peak = _place(env, kin, pick, T_release, PlaceConfig(compliance=ComplianceConfig()))
    assert place.phase is PlacePhase.FAILED and "blocked" in place.failure_reason
    assert peak <= ComplianceConfig().force_limit_n
    assert env.io.proprio().gripper_width_m < 0.01  # still holding it: nothing was let go on the rim
    assert not env.success().success


def test_the_simulated_wrist_reads_the_gripper_weight_upwards_as_a_real_one_does():
    env = TaskEnv("ram-insertion", "static", EnvConfig(render=False))
    env.reset(0)
    hold = env.io.hold()
    for _ in range(50):
        env.step(hold)
    p = env.io.proprio()
    assert p.wrench_tcp is not None and p.wrench_tcp.shape == (6,)
    f_world = p.T_world_tcp[:3, :3] @ p.wrench_tcp[:3]
    gripper_kg = 1.0 + 2 * 0.12  # housing and fingers (robot.mjcf)
    assert f_world[2] == pytest.approx(9.81 * gripper_kg, rel=0.05)
    assert np.linalg.norm(f_world[:2]) < 0.5
