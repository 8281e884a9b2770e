"""The robot model and the shared execution backend: kinematics, IK, motion, gripper, pick."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import down_grasp
from dualmanip.errors import InvalidInputError, WorkspaceError
from dualmanip.geometry import rotation_angle_rad
from dualmanip.robot.gripper import GraspDetector, GraspState
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics, Workspace
from dualmanip.robot.motion import CartesianServo, JointTrajectory
from dualmanip.robot.pick import PickPhase, PickPrimitive
from dualmanip.robot.spec import IIWA14, ROBOTIQ_2F140
from dualmanip.sim.robot_io import SimRobotIO, run_pick
from dualmanip.sim.simulation import Simulation
from dualmanip.sim.world import SceneExtras, WorldSpec

BOX_3CM = SceneExtras(
    worldbody='<body name="box" pos="0.6 0.1 0.0151"><freejoint/>'
    '<geom name="box_geom" type="box" size="0.015 0.015 0.015" mass="0.05" rgba="0.2 0.6 0.9 1"/></body>'
)


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(Simulation().model)


JOINT_BODIES = ["iiwa_link2", "iiwa_link4", "iiwa_link6", "iiwa_flange"]


def test_fk_zero_configuration_matches_iiwa14_offsets(kin):
    p = kin.body_positions(np.zeros(7), ["iiwa_link2", "iiwa_link4", "iiwa_link6", "iiwa_flange"])
    np.testing.assert_allclose(p[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(p[:, 2], np.cumsum([0.36, 0.42, 0.40, 0.126]), atol=1e-9)
    T = kin.fk(np.zeros(7))
    np.testing.assert_allclose(T[:3, 3], [0, 0, 1.306 + ROBOTIQ_2F140.tcp_offset_m], atol=1e-9)


def test_fk_link_offsets_hold_in_every_configuration(kin, rng):
    for _ in range(50):
        q = rng.uniform(kin.q_lower, kin.q_upper)
        p = kin.body_positions(q, JOINT_BODIES)
        assert p[0, 2] == pytest.approx(IIWA14.base_to_j2_m, abs=1e-9)  # J1 turns about the base's z
        np.testing.assert_allclose(np.linalg.norm(np.diff(p, axis=0), axis=1), [0.42, 0.40, 0.126], atol=1e-9)


def test_fk_joint_2_at_90_degrees_lays_the_arm_horizontal(kin):
    q = np.zeros(7)
    q[1] = np.pi / 2
    p = kin.body_positions(q, JOINT_BODIES)
    np.testing.assert_allclose(p[:, 2], IIWA14.base_to_j2_m, atol=1e-9)
    np.testing.assert_allclose(p[:, 0], np.cumsum([0.0, 0.42, 0.40, 0.126]), atol=1e-9)


def test_joint_and_velocity_limits_are_the_data_sheet_values(kin):
    np.testing.assert_allclose(np.rad2deg(kin.q_upper), [170, 120, 170, 120, 170, 120, 175], atol=1e-4)
    np.testing.assert_allclose(np.rad2deg(kin.dq_limit), [85, 85, 100, 75, 130, 135, 135])


def test_ik_reaches_95_percent_of_500_random_reachable_poses(kin):
    rng = np.random.default_rng(7)
    ok = 0
    for _ in range(500):
        T = kin.fk(rng.uniform(kin.q_lower, kin.q_upper))
        res = kin.solve(T, rng=rng)
        T_got = kin.fk(res.q_rad)
        pos_ok = np.linalg.norm(T_got[:3, 3] - T[:3, 3]) < 1e-3
        rot_ok = rotation_angle_rad(T_got[:3, :3], T[:3, :3]) < np.deg2rad(0.5)
        assert not res.reachable or (pos_ok and rot_ok), "a result flagged reachable must be within tolerance"
        assert np.all(res.q_rad >= kin.q_lower) and np.all(res.q_rad <= kin.q_upper)
        ok += int(res.reachable and pos_ok and rot_ok)
    assert ok >= 475


def test_ik_reports_unreachable_targets(kin):
    res = kin.solve(down_grasp(1.6, 0.0, 0.3), rng=np.random.default_rng(0))
    assert not res.reachable
    assert res.position_error_m > 0.1
    with pytest.raises(WorkspaceError, match="reaches"):
        Workspace().check(down_grasp(1.6, 0.0, 0.3))
    with pytest.raises(WorkspaceError, match="below the table"):
        Workspace().check(down_grasp(0.5, 0.0, -0.05))


def test_nan_and_malformed_poses_are_typed_errors(kin):
    T = down_grasp(0.5, 0.0, 0.2)
    T[0, 3] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        kin.solve(T)
    with pytest.raises(InvalidInputError, match="NaN"):
        Workspace().check(T)
    with pytest.raises(InvalidInputError, match="4x4"):
        kin.solve(np.eye(3))
    with pytest.raises(InvalidInputError, match="rotation"):
        kin.solve(np.diag([2.0, 1, 1, 1]))


def test_robot_io_refuses_nan_and_out_of_limit_commands():
    io = SimRobotIO(Simulation())
    with pytest.raises(InvalidInputError):
        io.apply(RobotCommand(np.full(7, np.nan), 0.1))
    with pytest.raises(InvalidInputError, match="limits"):
        io.apply(RobotCommand(np.full(7, 3.1), 0.1))
    assert io.last_command is None


def test_joint_trajectory_respects_velocity_limits(kin, rng):
    for _ in range(20):
        q0, q1 = rng.uniform(kin.q_lower, kin.q_upper, size=(2, 7))
        traj = JointTrajectory.plan(q0, q1, kin.dq_limit, speed_scale=0.7)
        ts = np.linspace(0, traj.duration_s, 200)
        v = np.array([traj.velocity_at(t) for t in ts])
        assert np.all(np.abs(v) <= 0.7 * kin.dq_limit + 1e-9)
        np.testing.assert_allclose(traj.at(0), q0)
        np.testing.assert_allclose(traj.at(traj.duration_s), q1)


def test_cartesian_servo_follows_a_moving_target(kin):
    servo = CartesianServo(kin)
    q = np.array(kin.q_rest)
    dt = 0.01
    for k in range(400):  # target circles at 10 cm/s
        t = k * dt
        target = down_grasp(0.55 + 0.05 * np.cos(t * 2), 0.05 * np.sin(t * 2), 0.25)
        q_next, pe, _ = servo.step(q, target, dt)
        assert np.all(np.abs(q_next - q) <= kin.dq_limit * dt + 1e-12)
        q = q_next
    assert pe < 0.01


def test_home_posture_is_collision_free():
    sim = Simulation()
    sim.step_control(50)
    assert sim.data.ncon == 0


def _pick_box(seed_offset: float = 0.0, scene: SceneExtras = BOX_3CM, world: WorldSpec = WorldSpec()):
    sim = Simulation(scene, world=world)
    io = SimRobotIO(sim)
    prim = PickPrimitive(ArmKinematics(sim.model))
    phase = run_pick(io, prim, down_grasp(0.6, 0.1, 0.022 + seed_offset))
    return sim, io, prim, phase


def test_gripper_grasps_and_lifts_a_3cm_box():
    sim, io, prim, phase = _pick_box()
    assert phase is PickPhase.DONE, prim.failure_reason
    box_z = sim.data.xpos[sim.id("body", "box")][2]
    assert box_z > 0.12, "the box was lifted with the gripper"
    width = io.proprio().gripper_width_m
    assert width == pytest.approx(0.03, abs=0.003)
    assert (
        prim.detector.classify(width_m=width, finger_speed_m_s=io.finger_speed_m_s(), commanded_opening_m=0.0)
        is GraspState.HOLDING
    )


def test_empty_close_says_no_object():
    sim = Simulation()
    io = SimRobotIO(sim)
    prim = PickPrimitive(ArmKinematics(sim.model))
    phase = run_pick(io, prim, down_grasp(0.6, -0.1, 0.05))
    assert phase is PickPhase.FAILED
    assert prim.failure_reason == "gripper closed on nothing"
    assert io.proprio().gripper_width_m < GraspDetector().empty_width_m


def test_a_thin_board_pinched_alone_is_held():
    # A memory module that slid in the pads until they pinch its 1.3 mm board alone (no chips) is still
    # held: the gripper reads 1.3 mm, not the ~0 of a close on nothing.
    assert GraspDetector().classify(width_m=0.0013, finger_speed_m_s=0.0, commanded_opening_m=0.0) is GraspState.HOLDING


def test_same_seed_same_trajectory_bit_for_bit():
    a, *_ = _pick_box()
    b, *_ = _pick_box()
    assert a.time_s == b.time_s
    assert np.array_equal(a.state(), b.state())


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, np.pi - 1e-6))
def test_rotation_vector_matches_scipy(seed, angle_rad):
    """The IK's rotation error (MuJoCo quaternion routines) is scipy's rotation vector, up to angle pi."""
    from scipy.spatial.transform import Rotation

    from dualmanip.robot.kinematics import rotation_vector

    axis = np.random.default_rng(seed).normal(size=3)
    axis /= np.linalg.norm(axis)
    R = Rotation.from_rotvec(axis * angle_rad).as_matrix()
    np.testing.assert_allclose(rotation_vector(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-9)


BAR_10CM = SceneExtras(  # 10 cm across the closing axis: the pads close on it from 140 mm, the servos saturate
    worldbody='<body name="box" pos="0.6 0.1 0.0151"><freejoint/>'
    '<geom name="box_geom" type="box" size="0.015 0.05 0.015" mass="0.05" rgba="0.2 0.6 0.9 1"/></body>'
)


def _sideways_shift_mm(coupled: bool) -> float:
    """Pick a 10 cm bar across its length, push it along the closing axis (2 N for 1 s) while the arm holds:
    how far it moved in the gripper (mm along the closing axis)."""
    sim, io, _, phase = _pick_box(scene=BAR_10CM, world=WorldSpec(coupled_fingers=coupled))
    assert phase is PickPhase.DONE
    box = sim.id("body", "box")

    def in_tcp() -> np.ndarray:
        T = io.proprio().T_world_tcp
        return T[:3, :3].T @ (sim.data.xpos[box] - T[:3, 3])

    before, hold = in_tcp(), io.hold()
    closing_world = io.proprio().T_world_tcp[:3, 1]
    sim.data.xfrc_applied[box, :3] = 2.0 * closing_world
    for _ in range(int(1.0 / sim.rates.control_dt_s)):
        io.apply(hold)
        sim.step_control()
    sim.data.xfrc_applied[box, :3] = 0.0
    return 1e3 * abs(in_tcp()[1] - before[1])


def test_coupled_fingers_keep_a_held_part_on_the_centre_line():
    # Two independent finger servos saturate at the grip force, so the part and fingers float sideways; the
    # 2F-140's linkage (coupled_fingers) moves the fingers as one, mirrored, and the part stays put.
    assert _sideways_shift_mm(coupled=False) > 3.0
    assert _sideways_shift_mm(coupled=True) < 0.5
