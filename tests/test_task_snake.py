"""snake-placement: the oracle solves it, wrong final states fail for the right reason, names resolve."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.oracle import oracle_success_rate, run_oracle
from dualmanip.sim.tasks.base import Layout
from dualmanip.sim.tasks.common import pose_xyz_yaw
from dualmanip.sim.tasks.snake_placement import MID, N_SEG, RADII_M, RIM_RADIUS_M, SEGS, planar_chain

TASK = "snake-placement"
RING_BENDS = np.full(N_SEG - 1, 2 * np.pi / N_SEG)  # curls the snake into a closed ring (6 cm radius)
FLOOR_Z_M = 0.006  # top of the bowl's floor, above the bowl origin


@pytest.fixture(scope="module")
def env() -> TaskEnv:
    return TaskEnv(TASK, "static", EnvConfig(render=False))


def _positions(env: TaskEnv) -> np.ndarray:
    st = env.task_state()
    return np.array([st.pos(s) for s in SEGS])


def _pose_snake(env: TaskEnv, xy_mid: np.ndarray, z_m: float, bends: np.ndarray = RING_BENDS) -> None:
    """Teleport the snake to lie flat with the given curve (freejoint + ball joints), at rest."""
    assert env.sim is not None
    m, d = env.sim.model, env.sim.data
    xy, heading = planar_chain(np.asarray(xy_mid, float), 0.0, bends)
    layout = Layout(0, {s: pose_xyz_yaw(xy[i, 0], xy[i, 1], z_m, heading[i]) for i, s in enumerate(SEGS)})
    free = env.sim.id("joint", "snake_free")
    d.qpos[m.jnt_qposadr[free] : m.jnt_qposadr[free] + 7] = [*xy[MID], z_m, 1, 0, 0, 0]
    for joint, q in env.task.initial_joint_qpos(layout).items():
        adr = m.jnt_qposadr[env.sim.id("joint", joint)]
        d.qpos[adr : adr + 4] = q
    dof = m.jnt_dofadr[free]
    d.qvel[dof : dof + 6 + 3 * (N_SEG - 1)] = 0.0
    mujoco.mj_forward(m, d)


def _step(env: TaskEnv, n: int, command: RobotCommand | None = None) -> None:
    for _ in range(n):
        env.step(command)


# -- (a) / (b) the oracle ---------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_oracle_solves_static(env: TaskEnv, seed: int) -> None:
    r = run_oracle(env, seed)
    assert r.success, r.reason


@pytest.mark.slow
def test_oracle_solves_14_of_15_static() -> None:
    rs = oracle_success_rate(TASK, "static", range(15))
    assert sum(r.success for r in rs) >= 14, [(r.seed, r.reason) for r in rs if not r.success]


@pytest.mark.parametrize("setting", ["single-change", "continuous"])
def test_oracle_runs_under_perturbation(setting: str) -> None:
    e = TaskEnv(TASK, setting, EnvConfig(render=False))
    r = run_oracle(e, 0)
    assert r.reason
    assert e.perturber.happened  # the head was grabbed and dragged before the grasp


# -- (c) wrong final states fail with the right reason ----------------------------------------------------
def test_snake_left_on_table_fails(env: TaskEnv) -> None:
    env.reset(3)
    _step(env, 10)
    s = env.success()
    assert not s.success and "beyond its rim radius" in s.reason


def test_snake_above_rim_fails(env: TaskEnv) -> None:
    env.reset(4)
    _pose_snake(env, env.task_state().pos("bowl")[:2], 0.25)
    _step(env, 3)  # falling, still well above the rim
    s = env.success()
    assert not s.success and "above its rim" in s.reason


def test_middle_outside_fails(env: TaskEnv) -> None:
    """A ring with only its middle three segments beyond the rim: 10 of 13 inside, but not the middle.
    The bowl is made contact-free and moved under the ring, so nothing is pushed while stepping."""
    env.reset(5)
    assert env.sim is not None
    m = env.sim.model
    _pose_snake(env, np.array([0.55, 0.0]), RADII_M[MID] + 0.0005)
    p = _positions(env)
    centre = p.mean(axis=0)
    out = (p[MID, :2] - centre[:2]) / np.linalg.norm(p[MID, :2] - centre[:2])
    bowl = env.sim.id("body", "bowl")
    m.geom_contype[m.geom_bodyid == bowl] = 0
    m.geom_conaffinity[m.geom_bodyid == bowl] = 0
    m.body_pos[bowl, :2] = p[MID, :2] - out * (RIM_RADIUS_M + 0.01)
    mujoco.mj_forward(m, env.sim.data)
    _step(env, 5)
    r = np.linalg.norm(_positions(env)[:, :2] - m.body_pos[bowl, :2], axis=1)
    assert (r > RIM_RADIUS_M).sum() == 3 and r[MID] > RIM_RADIUS_M
    s = env.success()
    assert not s.success and "middle is not in the bowl" in s.reason


def test_snake_still_falling_fails(env: TaskEnv) -> None:
    env.reset(6)
    _pose_snake(env, env.task_state().pos("bowl")[:2], FLOOR_Z_M + RADII_M[MID] + 0.035)
    _step(env, 5)  # dropped inside the bowl, below the rim, not yet landed
    s = env.success()
    assert not s.success and "still moving" in s.reason


def test_snake_touching_gripper_fails(env: TaskEnv) -> None:
    """The ring rests in the bowl, but the gripper pinches its head."""
    env.reset(7)
    assert env.sim is not None
    st = env.task_state()
    _pose_snake(env, st.pos("bowl")[:2], FLOOR_Z_M + RADII_M[MID] + 0.0005)
    _step(env, 30)
    T_head = st.T_world(SEGS[0])
    axis = T_head[:3, 0] / np.linalg.norm(T_head[:3, 0])
    y = np.array([-axis[1], axis[0], 0.0]) / np.linalg.norm(axis[:2])
    z = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
    T[:3, 3] = [*T_head[:2, 3], T_head[2, 3] - RADII_M[0] + 0.022]
    ik = ArmKinematics(env.sim.model).solve(T, env.io.proprio().q_rad)
    assert ik.reachable
    d, m = env.sim.data, env.sim.model
    d.qpos[env.io.q_adr] = ik.q_rad
    d.qpos[env.io.finger_q_adr] = RADII_M[0] + 0.002  # just open around the head, clear of the walls
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    _step(env, 40, RobotCommand(ik.q_rad, 0.0))  # close on the head and keep squeezing
    s = env.success()
    assert not s.success and "touching the gripper" in s.reason


def test_snake_resting_in_bowl_succeeds(env: TaskEnv) -> None:
    env.reset(8)
    _pose_snake(env, env.task_state().pos("bowl")[:2], FLOOR_Z_M + RADII_M[MID] + 0.0005)
    _step(env, 100)
    s = env.success()
    assert s.success, s.reason


# -- (d) names, regions, rest shape and layout ---------------------------------------------------------------
def test_catalogue_aliases_and_regions(env: TaskEnv) -> None:
    env.reset(0)
    assert env.sim is not None
    cat = env.task.catalogue()
    assert cat.get("Toy Snake").name == "soft snake"
    assert cat.get("plush snake").root_body == SEGS[MID]
    assert cat.get("dish").name == "bowl"
    for obj in cat.objects:
        for b in obj.bodies:
            env.sim.id("body", b)
        for region in obj.regions:
            assert region.bodies and all(env.sim.id("body", b) >= 0 for b in region.bodies)
    assert cat.get("snake").region("middle").bodies == tuple(SEGS[MID - 1 : MID + 2])


def test_rest_shape_straight_layout_curved(env: TaskEnv) -> None:
    """The compiled rest pose is straight along the root's x; the reset pose is the layout's curve."""
    env.reset(2)
    assert env.sim is not None and env.layout is not None
    rest = mujoco.MjData(env.sim.model)
    mujoco.mj_kinematics(env.sim.model, rest)
    root = env.sim.id("body", SEGS[MID])
    local = np.array(
        [rest.xmat[root].reshape(3, 3).T @ (rest.xpos[env.sim.id("body", s)] - rest.xpos[root]) for s in SEGS]
    )
    assert np.allclose(local[:, 1:], 0.0, atol=1e-9)
    assert np.allclose(np.diff(local[:, 0]), -0.029, atol=1e-9)  # head (seg0) at +x
    p = _positions(env)
    expected = np.array([env.layout.poses[s][:3, 3] for s in SEGS])
    assert np.abs(p[:, :2] - expected[:, :2]).max() < 0.01  # settled where laid out
    chord = np.linalg.norm(p[0, :2] - p[-1, :2])
    assert chord < 12 * 0.029 - 0.005  # curved, not straight


def _root_chroma(env: TaskEnv) -> tuple[np.ndarray, int]:
    """Chromaticities of the root segment's pixels in the wrist camera (robot at home), and their count."""
    from dualmanip.geometric.deform import chromaticity
    from dualmanip.sim.cameras import CameraRig

    assert env.sim is not None
    with CameraRig(env.sim.model, shadows=False) as rig:
        frame = rig.render(env.sim.data, rig.cameras[0])
    assert frame.rgb is not None
    on = frame.segmentation == env.sim.id("geom", f"{SEGS[MID]}_geom")
    return chromaticity(frame.rgb[on].astype(float)), int(on.sum())


def test_a_segments_spin_about_its_axis_shows_in_its_colours(env: TaskEnv) -> None:
    """The dorsal stripes are what let a camera see a capsule roll: rolled half a turn about its own axis the
    root segment fills the same pixels (its surface is axisymmetric) but shows no stripe."""
    from dualmanip.geometric.deform import chromaticity
    from dualmanip.sim.tasks import snake_placement as sp

    colours = chromaticity(255 * np.array([sp.GREEN_RGB, sp.YELLOW_RGB, sp.GREEN_STRIPE_RGB, sp.YELLOW_STRIPE_RGB]))
    gaps = np.linalg.norm(colours[:, None] - colours[None], axis=2)[np.triu_indices(4, 1)]
    assert gaps.min() > 0.3  # the two bands and their two stripes all read apart (8-bit chromaticity, as rendered)
    stripe = colours[2]  # the root segment is a green one
    env.reset(0)
    assert env.sim is not None
    _pose_snake(env, np.array([0.5, 0.0]), RADII_M[MID] + 0.001, np.zeros(N_SEG - 1))
    up, n_up = _root_chroma(env)
    free = env.sim.model.jnt_qposadr[env.sim.id("joint", "snake_free")]
    env.sim.data.qpos[free + 3 : free + 7] = [0, 1, 0, 0]  # half a turn about the root's x, its axis
    mujoco.mj_forward(env.sim.model, env.sim.data)
    down, n_down = _root_chroma(env)

    def stripe_share(c: np.ndarray) -> float:
        return float(np.mean(np.linalg.norm(c - stripe, axis=1) < 0.1))

    assert abs(n_up - n_down) < 0.1 * n_up
    assert stripe_share(up) > 0.1 and stripe_share(down) < 0.01, (stripe_share(up), stripe_share(down))
