"""Ground-truth material coordinates are exact: observed points map onto the rest shape within 1 mm."""

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dualmanip.geometry import swing_of
from dualmanip.pointcloud import backproject, fuse
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.material import MaterialMap
from dualmanip.sim.tasks.registry import all_task_names

CONFIG = EnvConfig(depth_noise=False, shadows=False)


def _move_and_deform(env: TaskEnv, bodies: tuple[str, ...], rng: np.random.Generator) -> None:
    m, d = env.sim.model, env.sim.data
    for b in bodies:
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b)
        for j in range(m.body_jntadr[bid], m.body_jntadr[bid] + m.body_jntnum[bid]):
            a = m.jnt_qposadr[j]
            jt = m.jnt_type[j]
            if jt == mujoco.mjtJoint.mjJNT_FREE:
                d.qpos[a : a + 2] += rng.uniform(-0.04, 0.04, 2)
                q = Rotation.from_euler("z", rng.uniform(-0.6, 0.6)) * Rotation.from_quat(
                    d.qpos[a + 3 : a + 7], scalar_first=True
                )
                d.qpos[a + 3 : a + 7] = q.as_quat(scalar_first=True)
            elif jt == mujoco.mjtJoint.mjJNT_BALL:
                d.qpos[a : a + 4] = Rotation.from_rotvec(rng.normal(0, 0.25, 3)).as_quat(scalar_first=True)
            else:
                lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-0.5, 0.5)
                d.qpos[a] = rng.uniform(max(lo, -0.6), min(hi, 0.6))
    mujoco.mj_forward(m, d)


def _check(env: TaskEnv, mat: MaterialMap) -> int:
    frames = env.rig.render_all(env.sim.data)
    cloud = fuse([backproject(f) for f in frames.values()])
    on = mat.is_object(cloud.geom_ids)
    pts, gids = cloud.points_world_m[on], cloud.geom_ids[on]
    X = mat.material_coords(env.sim.data, pts, gids)
    assert np.all(np.isfinite(X))
    dist = np.abs(mat.rest_sdf(X))
    assert np.percentile(dist, 99) < 1e-3 and dist.max() < 2e-3, f"max {dist.max() * 1e3:.2f} mm"
    np.testing.assert_allclose(mat.rest_to_world(env.sim.data, X, gids), pts, atol=1e-9)
    return int(on.sum())


@pytest.mark.parametrize("task", all_task_names())
def test_material_coordinates_lie_on_the_rest_surface_after_motion_and_deformation(task):
    env = TaskEnv(task, "static", CONFIG)
    env.reset(1)
    obj = env.task.catalogue().get(env.task.active_object)
    mat = MaterialMap(env.sim.model, obj)
    assert _check(env, mat) > 50, "the object should be visible at reset"
    _move_and_deform(env, obj.bodies, np.random.default_rng(0))
    assert _check(env, mat) > 50
    env.close()


@pytest.mark.parametrize("task", all_task_names())
def test_rest_surface_samples_are_on_the_outer_surface(task):
    env = TaskEnv(task, "static", EnvConfig(render=False))
    env.reset(0)
    mat = MaterialMap(env.sim.model, env.task.catalogue().get(env.task.active_object))
    pts, geoms = mat.sample_rest_surface(1024, np.random.default_rng(0))
    assert pts.shape == (1024, 3) and len(geoms) == 1024
    np.testing.assert_array_less(np.abs(mat.rest_sdf(pts)), 1e-3)


@pytest.mark.parametrize("task", all_task_names())
def test_oracle_grasp_contacts_on_the_whole_surface_lie_between_the_pads(task):
    """corr-eval's ground truth: the oracle grasp's two contacts on the full geometry (both faces, seen or
    not), on the rest surface, on opposite sides of the grasp centre along the closing axis."""
    from dualmanip.geometric.evaluation.sequences import surface_contacts

    env = TaskEnv(task, "static", EnvConfig(render=False))
    env.reset(0)
    mat = MaterialMap(env.sim.model, env.task.catalogue().get(env.task.active_object))
    T = env.task.oracle_grasp(env.task_state())
    world, rest, geoms = surface_contacts(env, mat, T, np.random.default_rng(0))
    env.close()
    assert world.shape == rest.shape == (2, 3) and mat.is_object(geoms).all()
    np.testing.assert_array_less(np.abs(mat.rest_sdf(rest)), 1e-3)
    y = (world - T[:3, 3]) @ T[:3, 1]  # along the closing axis
    assert y[0] < 0 < y[1]
    np.testing.assert_allclose(mat.rest_to_world(env.sim.data, rest, geoms), world, atol=1e-9)


def test_untwist_removes_a_capsules_spin_about_its_own_axis_and_nothing_else():
    """corr-eval's twist-free truth: a snake segment spun about its own axis by 60 degrees moves its material
    but not its surface; `untwist` puts the spun material back where it was. The segment's pose is written
    directly (its geom frame turned about the capsule's axis, the geom's z), so nothing else moves."""
    env = TaskEnv("snake-placement", "static", EnvConfig(render=False))
    env.reset(0)
    m, d = env.sim.model, env.sim.data
    obj = env.task.catalogue().get(env.task.active_object)
    mat = MaterialMap(m, obj)
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "snake_seg3_geom")
    assert m.body(int(m.geom_bodyid[g])).name in obj.axisymmetric_bodies
    rest, geoms = mat.sample_rest_surface(4000, np.random.default_rng(0))
    rest, geoms = rest[geoms == g][:8], geoms[geoms == g][:8]
    R_ref = mat.geom_rotations(d, geoms)
    before = mat.rest_to_world(d, rest, geoms)
    b = int(m.geom_bodyid[g])

    def turn(S: np.ndarray) -> None:  # the segment (body and geom frames) turned by S about its centre
        c = d.geom_xpos[g].copy()
        d.xpos[b] = c + S @ (d.xpos[b] - c)
        d.xmat[b] = (S @ d.xmat[b].reshape(3, 3)).ravel()
        d.geom_xmat[g] = (S @ d.geom_xmat[g].reshape(3, 3)).ravel()

    R_g = d.geom_xmat[g].reshape(3, 3).copy()
    turn(R_g @ Rotation.from_euler("z", 60, degrees=True).as_matrix() @ R_g.T)  # about the capsule's axis
    after = mat.rest_to_world(d, rest, geoms)
    assert np.linalg.norm(after - before, axis=1).min() > 5e-3  # the material moved around the ring …
    np.testing.assert_allclose(mat.untwist(d, after, geoms, R_ref), before, atol=1e-9)  # … and back
    # The segment also swings (its axis turns 20 degrees about a perpendicular one): the swing stays, only
    # the spin is removed.
    swing = Rotation.from_rotvec(np.deg2rad(20) * R_g[:, 0]).as_matrix()
    turn(swing)
    c = d.geom_xpos[g]
    expect = c + (before - c) @ swing.T
    np.testing.assert_allclose(mat.untwist(d, mat.rest_to_world(d, rest, geoms), geoms, R_ref), expect, atol=1e-9)
    env.close()


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_swing_of_keeps_the_axis_motion_and_drops_the_spin(seed):
    """R = swing @ twist: swing moves the axis as R does and turns about an axis perpendicular to it; the
    rest is a rotation about the axis itself."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng).as_matrix()
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    S = swing_of(R, axis)
    np.testing.assert_allclose(S @ axis, R @ axis, atol=1e-9)
    assert abs(Rotation.from_matrix(S).as_rotvec() @ axis) < 1e-9
    twist = S.T @ R
    np.testing.assert_allclose(twist @ axis, axis, atol=1e-9)
