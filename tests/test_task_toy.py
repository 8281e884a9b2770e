"""toy-positioning: the oracle solves it, wrong final states fail for the right reason, names resolve."""

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.oracle import run_oracle
from dualmanip.sim.tasks.toy_positioning import STAND_Z_M, TOY_BODIES, TOY_SERVOS, ToyPositioning

NO_RENDER = EnvConfig(render=False)


def _env(setting: str = "static", seed: int = 0) -> TaskEnv:
    # The task instance, not its name: these tests need only this task's module.
    env = TaskEnv(ToyPositioning(), setting, NO_RENDER)
    env.reset(seed)
    return env


def _midpoint_and_facing(env: TaskEnv) -> tuple[np.ndarray, float]:
    """The figurines' midpoint (xy, m) and a toy heading (rad) facing across their line."""
    st = env.task_state()
    a, b = st.pos("monster")[:2], st.pos("astronaut")[:2]
    return (a + b) / 2, float(np.arctan2(b[1] - a[1], b[0] - a[0]) + np.pi / 2)


def _put_toy(env: TaskEnv, xyz: np.ndarray, R: np.ndarray, vel: np.ndarray | None = None) -> None:
    """Teleport the toy's torso (free joint) to a world pose, limbs at rest, optionally with a velocity."""
    m, d = env.sim.model, env.sim.data
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "toy_free")
    qa, va = m.jnt_qposadr[j], m.jnt_dofadr[j]
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    d.qpos[qa : qa + 7] = [*xyz, w, x, y, z]
    d.qvel[va : va + 6] = 0.0 if vel is None else vel
    mujoco.mj_forward(m, d)


def _yaw(a: float) -> np.ndarray:
    return Rotation.from_euler("z", a).as_matrix()


def _step(env: TaskEnv, seconds: float, command: RobotCommand | None = None) -> None:
    for _ in range(int(round(seconds / env.sim.rates.control_dt_s))):
        env.step(command)


# -- the oracle -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_oracle_solves_static_seeds(seed):
    env = TaskEnv(ToyPositioning(), "static", NO_RENDER)
    r = run_oracle(env, seed)
    assert r.success, r.reason
    st = env.task_state()
    assert st.T_world("toy")[2, 2] > np.cos(np.deg2rad(10.0))  # it stands, not merely leans within 25 degrees


@pytest.mark.slow
def test_oracle_solves_at_least_14_of_15_static_seeds():
    env = TaskEnv(ToyPositioning(), "static", NO_RENDER)
    results = [run_oracle(env, s) for s in range(15)]
    assert sum(r.success for r in results) >= 14, [r.reason for r in results if not r.success]


@pytest.mark.slow
@pytest.mark.parametrize("setting", ["single-change", "continuous"])
def test_oracle_copes_with_the_dynamic_settings(setting):
    env = TaskEnv(ToyPositioning(), setting, NO_RENDER)
    results = [run_oracle(env, s) for s in range(5)]
    assert all(r.reason for r in results)
    assert sum(r.success for r in results) >= 3, [r.reason for r in results if not r.success]


# -- the referee: one wrong final state per reason -----------------------------------------------------
def test_toy_where_it_started_is_not_between():
    env = _env()
    _step(env, 0.2)
    s = env.success()
    assert not s.success and "not between" in s.reason


def test_toy_lying_between_the_figurines_is_not_upright():
    env = _env()
    mid, facing = _midpoint_and_facing(env)
    _put_toy(env, np.array([*mid, 0.03]), _yaw(facing) @ Rotation.from_euler("y", -np.pi / 2).as_matrix())
    _step(env, 0.5)
    s = env.success()
    assert not s.success and "not upright" in s.reason


def test_toy_still_falling_onto_the_midpoint_is_still_moving():
    env = _env()
    mid, facing = _midpoint_and_facing(env)
    _put_toy(env, np.array([*mid, STAND_Z_M + 0.1]), _yaw(facing), vel=np.array([0, 0, -0.5, 0, 0, 0]))
    _step(env, 0.02)
    s = env.success()
    assert not s.success and "still moving" in s.reason


def test_toy_standing_between_but_held_is_still_in_the_gripper():
    env = _env()
    mid, facing = _midpoint_and_facing(env)
    _put_toy(env, np.array([*mid, STAND_Z_M + 0.001]), _yaw(facing))
    _step(env, 0.3)  # let it stand
    T_grasp = env.task.oracle_grasp(env.task_state())
    ik = ArmKinematics(env.sim.model).solve(T_grasp, env.io.proprio().q_rad)
    assert ik.reachable
    # Put the open hand around the torso and close it (the arm servos then hold that posture).
    env.sim.data.qpos[:7] = ik.q_rad
    mujoco.mj_forward(env.sim.model, env.sim.data)
    _step(env, 1.0, RobotCommand(ik.q_rad, 0.0))
    assert env.object_grasped()
    s = env.success()
    assert not s.success and "in the gripper" in s.reason
    # Let go and back off: the same toy now succeeds, so the only fault above was the grip.
    _step(env, 0.8, RobotCommand(ik.q_rad, 0.14))
    T_up = T_grasp.copy()
    T_up[2, 3] += 0.15
    up = ArmKinematics(env.sim.model).solve(T_up, ik.q_rad)
    _step(env, 2.0, RobotCommand(up.q_rad, 0.14))
    s = env.success()
    assert s.success, s.reason


# -- perturbations ----------------------------------------------------------------------------------------
def test_single_change_displaces_turns_and_reposes_the_toy_which_keeps_standing():
    env = _env("single-change", seed=3)
    plan = env.plan
    assert set(plan.joint_targets) == set(TOY_SERVOS)
    assert plan.joint_targets["toy_hip_r_a"] == pytest.approx(-plan.joint_targets["toy_hip_l_a"])  # a stride
    start = env.task_state().pos("toy")
    env.perturber.start_at(1.0)  # no method approves a grasp here: the change comes on the clock
    _step(env, 3.0)  # the change lasts under 1.5 s
    assert env.perturber.finished
    st = env.task_state()
    moved = np.linalg.norm(st.pos("toy")[:2] - start[:2])
    assert moved == pytest.approx(np.linalg.norm(plan.displacement_m), abs=0.02)
    assert st.T_world("toy")[2, 2] > np.cos(np.deg2rad(5.0))  # still standing
    m, d = env.sim.model, env.sim.data
    for act, (joint, _) in TOY_SERVOS.items():
        q = d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)]]
        assert q == pytest.approx(plan.joint_targets[act], abs=0.05), joint
    assert "not between" in env.success().reason


def test_perturbations_keep_the_toy_in_reach_and_clear_of_the_figurines():
    task = ToyPositioning()
    for seed in range(20):
        layout = task.sample_layout(np.random.default_rng([seed, 0]), seed)
        plan = task.perturbation("single-change", np.random.default_rng([seed, 1]), layout)
        end = layout.poses["toy"][:3, 3] + np.array([*plan.displacement_m, 0.0])
        assert task.perturbation_valid(layout, end)
        for fig in ("monster", "astronaut"):
            assert np.linalg.norm(end[:2] - layout.poses[fig][:2, 3]) > 0.15


def test_continuous_motion_moves_the_limbs_until_grasped():
    env = _env("continuous", seed=2)
    env.perturber.start_at(env.plan.start_s)  # no method approves a grasp here: the motion starts on the clock
    m, d = env.sim.model, env.sim.data
    adr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "toy_shoulder_l")]
    qs = []
    for _ in range(6):
        _step(env, 0.5)
        qs.append(d.qpos[adr])
    assert np.ptp(qs) > 0.1
    assert env.task_state().T_world("toy")[2, 2] > np.cos(np.deg2rad(5.0))


# -- layout and names ---------------------------------------------------------------------------------
def test_layout_spaces_the_figurines_and_keeps_the_toy_off_their_line():
    task = ToyPositioning()
    for seed in range(30):
        lay = task.sample_layout(np.random.default_rng([seed, 0]), seed)
        a, b, toy = (lay.poses[k][:2, 3] for k in ("monster", "astronaut", "toy"))
        assert 0.25 <= np.linalg.norm(b - a) <= 0.40
        assert min(np.linalg.norm(toy - a), np.linalg.norm(toy - b)) >= 0.17
        assert task.perturbation_valid(lay, lay.poses["toy"][:3, 3])


def test_catalogue_aliases_and_regions_resolve_to_model_bodies():
    env = _env()
    cat = env.task.catalogue()
    for alias in ("Ultraman", "toy", "action figure", "hero figure"):
        assert cat.get(alias).name == "ultraman toy"
    assert cat.get("kaiju").name == cat.get("monster figurine").name == "monster"
    assert cat.get("spaceman").name == cat.get("astronaut figurine").name == "astronaut"
    toy = cat.get("ultraman toy")
    assert toy.kind == "articulated" and toy.root_body == "toy" and set(toy.bodies) == set(TOY_BODIES)
    assert {r.name for r in toy.regions} == {"torso", "head", "arms", "legs"}
    for obj in cat.objects:
        for b in (*obj.bodies, *[rb for r in obj.regions for rb in r.bodies]):
            assert mujoco.mj_name2id(env.sim.model, mujoco.mjtObj.mjOBJ_BODY, b) >= 0, b
    for act in TOY_SERVOS:
        assert mujoco.mj_name2id(env.sim.model, mujoco.mjtObj.mjOBJ_ACTUATOR, act) >= 0, act


def test_toy_is_sized_and_massed_like_a_posable_figure():
    env = _env()
    m, st = env.sim.model, env.task_state()
    mass = sum(m.body_mass[st.body_id(b)] for b in TOY_BODIES)
    assert 0.15 <= mass <= 0.25
    ids = [st.body_id(b) for b in TOY_BODIES]
    d = env.sim.data
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in ids]
    top = max(d.geom_xpos[g][2] + m.geom_rbound[g] for g in geoms)
    assert 0.18 <= top <= 0.24  # bounding spheres overshoot the head's top by a few mm
    assert all(m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH for g in geoms)
