"""Ground-truth material coordinates are exact: observed points map onto the rest shape within 1 mm."""

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dualmanip.sim.cameras import backproject, fuse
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
    from dualmanip.geometric.evaluate import surface_contacts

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
