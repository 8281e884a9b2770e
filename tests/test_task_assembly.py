"""The three PC-assembly tasks (ram-insertion, gpu-insertion, fan-placement): oracle, referee, catalogue, layout.

Wrong final states are made by writing the active object's freejoint (and, for "still in the gripper", the
arm's joints via IK) and then either stepping a little (states that physics keeps) or only running
``mj_forward`` (states the contact solver would immediately undo, e.g. a module tilted inside its slot —
the referee must still call them out).
"""

import re

import mujoco
import numpy as np
import pytest

from dualmanip.geometry import invert_T, make_T, yaw_matrix
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.oracle import oracle_success_rate
from dualmanip.sim.tasks import fan_placement, gpu_insertion, pc_chassis, ram_insertion
from dualmanip.sim.tasks.common import in_reach
from dualmanip.sim.tasks.registry import get_task

ASSEMBLY = ("ram-insertion", "gpu-insertion", "fan-placement")
INSERTIONS = {"ram-insertion": ram_insertion.INSERTION, "gpu-insertion": gpu_insertion.INSERTION}
# Width between the pads when the oracle's grasp holds each object (m).
HELD_WIDTH_M = {
    "ram-insertion": pc_chassis.RAM_PCB_M + 2 * ram_insertion.CHIP_M,
    "gpu-insertion": pc_chassis.GPU_PCB_M / 2 - gpu_insertion.SHROUD_Y_M[0],
    "fan-placement": pc_chassis.FAN_SIZE_M,
}
NO_RENDER = EnvConfig(render=False)


def _env(task: str, seed: int = 0) -> TaskEnv:
    env = TaskEnv(task, "static", NO_RENDER)
    env.reset(seed)
    return env


def _root(env: TaskEnv) -> str:
    return env.task.catalogue().get(env.task.active_object).root_body


def _put(env: TaskEnv, T_world: np.ndarray, *, lin_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    """Teleport the active object to ``T_world`` (its root frame) with the given linear velocity."""
    m, d = env.sim.model, env.sim.data
    j = m.body_jntadr[env.task_state().body_id(_root(env))]
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, T_world[:3, :3].reshape(-1))
    d.qpos[m.jnt_qposadr[j] : m.jnt_qposadr[j] + 7] = [*T_world[:3, 3], *q]
    d.qvel[m.jnt_dofadr[j] : m.jnt_dofadr[j] + 6] = [*lin_vel, 0.0, 0.0, 0.0]
    mujoco.mj_forward(m, d)


def _step(env: TaskEnv, n: int) -> None:
    for _ in range(n):
        env.step(None)


def _seated(env: TaskEnv) -> np.ndarray:
    """Where the active object belongs: a module 0.2 mm above its slot's floor, the fan on its seat."""
    st = env.task_state()
    if env.task.name in INSERTIONS:
        ins = INSERTIONS[env.task.name]
        return st.T_world(ins.slot_body) @ make_T(np.eye(3), np.array([0, 0, -ins.spec.depth_m + 2e-4]))
    return st.T_world(pc_chassis.FAN_MOUNT_BODY) @ make_T(
        np.eye(3), np.array([0, 0, fan_placement.FAN_HALF_H_M + 2e-4])
    )


def _about_x(T: np.ndarray, angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return T @ make_T(np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), np.zeros(3))


def _about_z(T: np.ndarray, angle_rad: float, lift_m: float = 0.0) -> np.ndarray:
    return T @ make_T(yaw_matrix(angle_rad), np.array([0.0, 0.0, lift_m]))


# -- (a), (b) the oracle --------------------------------------------------------------------------------
@pytest.mark.parametrize("task", ASSEMBLY)
def test_oracle_solves_the_first_two_static_seeds(task):
    results = oracle_success_rate(task, "static", range(2))
    assert all(r.success for r in results), [r.reason for r in results]


@pytest.mark.slow
@pytest.mark.parametrize("task", ASSEMBLY)
def test_oracle_solves_at_least_14_of_15_static_seeds(task):
    results = oracle_success_rate(task, "static", range(15))
    assert sum(r.success for r in results) >= 14, [(r.seed, r.reason) for r in results if not r.success]


# -- (c) the referee -------------------------------------------------------------------------------------
@pytest.mark.parametrize("task", ASSEMBLY)
def test_correct_final_state_is_judged_a_success_and_stays_put(task):
    env = _env(task)
    _put(env, _seated(env))
    _step(env, 50)  # 0.5 s: the module must stay upright in its slot, the fan flat on its seat
    s = env.success()
    assert s.success, s.reason


@pytest.mark.parametrize("task", ASSEMBLY)
def test_object_left_where_it_started_is_not_in_place(task):
    env = _env(task)
    _step(env, 5)
    s = env.success()
    assert not s.success
    assert ("is not in the" in s.reason) if task in INSERTIONS else ("from the fan mount's centre" in s.reason)


@pytest.mark.parametrize("task", sorted(INSERTIONS))
def test_module_resting_above_its_slot_is_not_deep_enough(task):
    env = _env(task)
    _put(env, _about_z(_seated(env), 0.0, 0.015))
    _step(env, 2)
    s = env.success()
    assert not s.success and "is only" in s.reason and "mm into the" in s.reason, s.reason


@pytest.mark.parametrize("task", sorted(INSERTIONS))
def test_module_tilted_in_its_slot_fails(task):
    env = _env(task)
    _put(env, _about_x(_seated(env), np.deg2rad(10.0)))  # solver would undo it: judge the pose as is
    s = env.success()
    assert not s.success and "tilted 10.0 deg" in s.reason, s.reason


def test_fan_tilted_over_its_mount_fails():
    env = _env("fan-placement")
    _put(env, _about_x(_about_z(_seated(env), 0.0, 0.02), np.deg2rad(20.0)))
    s = env.success()
    assert not s.success and "tilted 20.0 deg" in s.reason, s.reason


def test_fan_turned_45_degrees_on_its_seat_fails():
    env = _env("fan-placement")
    _put(env, _about_z(_seated(env), np.pi / 4))  # at 45 deg its frame misses the corner posts
    _step(env, 20)
    s = env.success()
    turned = re.search(r"fan is turned ([\d.]+) deg", s.reason)
    assert not s.success and turned and abs(float(turned.group(1)) - 45.0) < 2.0, s.reason


def test_fan_held_above_its_seat_fails():
    env = _env("fan-placement")
    _put(env, _about_z(_seated(env), np.pi / 2, 0.03))  # a quarter turn is still square to the mount
    _step(env, 2)
    s = env.success()
    assert not s.success and "above the mount's seat" in s.reason, s.reason


@pytest.mark.parametrize("task", ASSEMBLY)
def test_object_still_moving_fails(task):
    env = _env(task)
    _put(env, _seated(env), lin_vel=(0.0, 0.0, 0.3))
    s = env.success()
    assert not s.success and "still moving" in s.reason, s.reason


@pytest.mark.parametrize("task", ASSEMBLY)
def test_object_still_in_the_gripper_fails(task):
    env = _env(task)
    _put(env, _seated(env))
    m, d = env.sim.model, env.sim.data
    ik = ArmKinematics(m).solve(env.task.oracle_grasp(env.task_state()), env.io.proprio().q_rad)
    assert ik.reachable
    d.qpos[env.io.q_adr] = ik.q_rad
    d.qpos[env.io.finger_q_adr] = HELD_WIDTH_M[task] / 2 - 2e-4  # pads pressed 0.2 mm into the object
    mujoco.mj_forward(m, d)
    s = env.success()
    assert not s.success and "still in the gripper" in s.reason, s.reason


# -- (d) catalogue and layout ---------------------------------------------------------------------------
@pytest.mark.parametrize("task", ASSEMBLY)
def test_catalogue_aliases_and_regions_resolve(task):
    env = _env(task)
    cat, m = env.task.catalogue(), env.sim.model
    for obj in cat.objects:
        for alias in (obj.name, *obj.aliases):
            assert cat.get(alias.upper()) is obj
        for region in obj.regions:
            assert obj.region(region.name) is region
            for b in region.bodies:
                assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) >= 0, (obj.name, region.name, b)
    chassis = cat.get("pc case")
    assert {r.name for r in chassis.regions} >= {"RAM slot", "PCIe slot", "fan mount"}
    active = cat.get(env.task.active_object)
    assert active.manipulable
    assert {"ram-insertion": "top edge", "gpu-insertion": "bracket", "fan-placement": "frame"}[task] in {
        r.name for r in active.regions
    }
    geoms = [g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name in active.bodies]
    prim = {int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_CYLINDER), int(mujoco.mjtGeom.mjGEOM_SPHERE)}
    assert geoms and all(int(m.geom_type[g]) in prim for g in geoms)  # primitives only: exact rest-shape SDFs


@pytest.mark.parametrize("task", ASSEMBLY)
def test_layouts_jitter_the_chassis_and_keep_objects_clear_and_in_reach(task):
    t = get_task(task)
    chassis_xy = []
    for seed in range(30):
        layout = t.sample_layout(np.random.default_rng([seed, 0]), seed)
        Tc = layout.poses[pc_chassis.CHASSIS_BODY]
        chassis_xy.append(Tc[:2, 3])
        assert np.all(np.abs(Tc[:2, 3] - pc_chassis.CHASSIS_XY_M) <= pc_chassis.CHASSIS_JITTER_M + 1e-9)
        assert abs(np.arctan2(Tc[1, 0], Tc[0, 0])) <= np.deg2rad(15.0) + 1e-9
        for name, T in layout.poses.items():
            if name == pc_chassis.CHASSIS_BODY:
                continue
            assert in_reach(T[:2, 3]) and np.hypot(*T[:2, 3]) <= pc_chassis.MAX_GRASP_RADIUS_M
            local = (invert_T(Tc) @ T)[:2, 3]
            assert np.any(np.abs(local) > np.asarray(pc_chassis.TRAY_HALF_M) + 0.05), (seed, name)
    assert np.ptp(np.asarray(chassis_xy), axis=0).min() > 0.05  # the chassis really moves between seeds
