"""The compliant insertion: on a spring-floor model (the law alone) and in the simulator (the whole primitive)."""

from __future__ import annotations

import numpy as np
import pytest

from dualmanip.robot.compliance import ComplianceConfig, CompliantInsertion, InsertStatus
from dualmanip.robot.pick import PickPhase
from dualmanip.robot.place import PlaceConfig, PlacePhase, PlacePrimitive
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.insertion_check import run_trial
from dualmanip.sim.oracle import oracle_pick, oracle_release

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
    law, T_tcp, peak = _run_law(0.004)  # the plan 4 mm too deep: nothing deeper anywhere, so it is the seat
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


# Offsets just past each fixture's lead-in (2 mm, the slots' clearance and chamfers absorb by themselves):
# the card 3-3.5 mm along its slot (1.5 mm clearance + 1 mm chamfer a side; in scene 1 the card goes in by
# position from 3 mm), the fan 3 mm across its seat (2 mm clearance a side and 1 mm the lead-in takes: its
# edge lands on a 12 mm corner post, the fan's systematic 5.8-degree tilt).
OFF_THE_SLOT = [
    ("gpu-insertion", 0, (3.0, 0.0, 0.0)),
    ("gpu-insertion", 1, (3.5, 0.0, 0.0)),
    ("fan-placement", 0, (0.0, 3.0, 0.0)),
]


@pytest.mark.parametrize(("task_name", "seed", "offset_mm"), OFF_THE_SLOT)
def test_a_part_released_past_the_lead_in_is_seated_by_the_compliant_insertion_alone(task_name, seed, offset_mm):
    plain = run_trial(task_name, seed, offset_mm, compliant=False)
    assert not plain.success and plain.failure in ("placement off", "tilted", "across the slot")
    compliant = run_trial(task_name, seed, offset_mm, compliant=True)
    assert compliant.success, compliant.reason
    assert compliant.insertion.startswith("seated")
    assert compliant.peak_force_n is not None and compliant.peak_force_n <= ComplianceConfig().force_limit_n


def test_a_blocked_slot_stops_the_insertion_below_the_force_limit_and_backs_off():
    env = TaskEnv("ram-insertion", "static", EnvConfig(render=False))
    env.reset(0)
    sim = env.sim
    floor = sim.id("geom", "pc_dimm_base")
    sim.model.geom_pos[floor, 2] += 0.012  # something sticks out of the slot, 4 mm above its rails
    pick, kin = oracle_pick(env, lambda command, _phase: bool(env.step(command)[3]))
    assert pick.phase is PickPhase.DONE
    place = PlacePrimitive(kin, PlaceConfig(compliance=ComplianceConfig()))
    place.reset(oracle_release(env), env.io.proprio(), q_cmd=pick.q_cmd)
    while not place.finished:
        env.step(place.step(env.io.proprio(), sim.rates.control_dt_s))
    assert place.phase is PlacePhase.FAILED and "blocked" in place.failure_reason
    assert place.insertion is not None and place.insertion.peak_force_n <= ComplianceConfig().force_limit_n
    assert env.io.proprio().gripper_width_m > 0.004  # still holding it: nothing was let go on the rim
    assert env.io.proprio().T_world_tcp[2, 3] > place.T_world_release[2, 3] + 0.01  # and backed off above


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
