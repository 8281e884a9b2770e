"""A user's own mesh object: the object store, its tasks, exact material coordinates, and a tiny training run.

The meshes are ones this project did not make: pybullet_data's duck and Lego brick (the test extra).
"""

import os
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from dualmanip.cell import CAMERAS
from dualmanip.errors import ConfigError, UnknownNameError
from dualmanip.geometry import make_T, transform_points
from dualmanip.objects import store
from dualmanip.objects.prepare import PrepareOptions, add_object
from dualmanip.sim.cameras import CameraRig
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.material import MaterialMap, template_from_material
from dualmanip.sim.tasks.registry import all_task_names, get_task

pybullet_data = pytest.importorskip("pybullet_data")
DATA = Path(pybullet_data.getDataPath())
DUCK, LEGO = DATA / "duck.obj", DATA / "lego" / "lego.obj"
FAST = PrepareOptions(scale=0.05, up="y", collision="hull")  # one convex hull: a second, not CoACD's 30


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    """A user directory holding the duck, for this module only."""
    root = tmp_path_factory.mktemp("home")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DUALMANIP_HOME", str(root))
        add_object(DUCK, "duck", FAST)
        yield root


def test_an_added_object_is_listed_with_its_two_tasks_and_removed_with_its_files(home, tmp_path, monkeypatch):
    spec = store.load_object("duck")
    assert spec.textured and spec.hulls == 1
    ext = np.array(spec.extents_m)
    assert np.all((ext > 0.05) & (ext < 0.09))  # 5.8 x 8.3 x 7.7 cm at scale 0.05
    names = all_task_names()
    assert {"place-duck-in-bowl", "place-duck-on-plate"} <= set(names)
    assert get_task("place-duck-on-plate").instruction == "place the duck on the plate"
    # a second home: add, then remove; nothing of it remains, and its tasks are gone
    monkeypatch.setenv("DUALMANIP_HOME", str(tmp_path))
    add_object(LEGO, "brick", PrepareOptions(scale=0.1, collision="hull"))
    (store.checkpoint_path("brick")).parent.mkdir(parents=True)
    store.checkpoint_path("brick").write_bytes(b"x")
    assert "place-brick-in-bowl" in all_task_names()
    removed = store.remove_object("brick")
    assert store.checkpoint_path("brick") in removed
    assert store.list_objects() == [] and "place-brick-in-bowl" not in all_task_names()
    with pytest.raises(UnknownNameError, match="user object"):
        store.load_object("brick")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"name": "Duck!"}, "lower-case"),
        ({"opts": PrepareOptions(scale=1.0, up="y", collision="hull")}, "e.g. --scale 0.07"),  # 1.7 m: a scale
        ({"opts": PrepareOptions(scale=0.05, up="w")}, "--up"),
        ({"mesh": Path("/nonexistent/duck.obj")}, "does not exist"),
    ],
)
def test_bad_object_input_is_a_config_error_that_says_what_to_do(tmp_path, monkeypatch, kwargs, message):
    monkeypatch.setenv("DUALMANIP_HOME", str(tmp_path))
    args = {"mesh": DUCK, "name": "duck", "opts": FAST, **kwargs}
    with pytest.raises(ConfigError, match=re.escape(message)):
        add_object(args["mesh"], args["name"], args["opts"])
    assert store.list_objects() == []


def test_a_corrupt_mesh_or_an_existing_name_is_refused(home, tmp_path):
    bad = tmp_path / "broken.obj"
    bad.write_text("v 0 0 nonsense\nf 1 2\n")
    with pytest.raises(ConfigError):
        add_object(bad, "broken", FAST)
    with pytest.raises(ConfigError, match="--force"):
        add_object(DUCK, "duck", FAST)


def _duck_env(setting: str = "static") -> TaskEnv:
    env = TaskEnv("place-duck-in-bowl", setting, EnvConfig(render=False))
    env.reset(0)
    return env


def test_mesh_material_coordinates_are_carried_exactly_under_a_rigid_motion(home):
    env = _duck_env()
    m, d = env.sim.model, env.sim.data
    mat = MaterialMap(m, env.task.catalogue().get("duck"))
    rest, geoms = mat.sample_rest_surface(500, np.random.default_rng(0))
    assert np.all(m.geom_group[geoms] == 1)  # the visual mesh, never the hidden contact hull
    rng = np.random.default_rng(3)
    for _ in range(3):  # move the free body anywhere, turned anyhow
        q = rng.normal(size=4)
        d.qpos[m.jnt_qposadr[m.body_jntadr[mat.root_id]] :][:7] = [*rng.uniform(-0.3, 0.3, 3), *(q / np.linalg.norm(q))]
        mujoco.mj_kinematics(m, d)
        world = mat.rest_to_world(d, rest, geoms)
        np.testing.assert_allclose(mat.material_coords(d, world, geoms), rest, atol=1e-9)
        # the same motion the body made: one rigid transform maps rest to world for every point
        T = make_T(d.xmat[mat.root_id].reshape(3, 3), d.xpos[mat.root_id])
        np.testing.assert_allclose(transform_points(T, rest), world, atol=1e-9)


def test_rendered_duck_pixels_map_onto_the_rest_mesh_and_the_template_faces_out(home):
    env = _duck_env()
    mat = MaterialMap(env.sim.model, env.task.catalogue().get("duck"))
    rig = CameraRig(env.sim.model, width_px=320, height_px=240, shadows=False)
    seen = 0
    for cam in CAMERAS:
        f = rig.render(env.sim.data, cam, rgb=False)
        on = mat.is_object(f.segmentation)
        v, u = np.nonzero(on & (f.depth_m > 0))
        seen += len(u)
        rays = np.stack(
            [(u - f.intrinsics.cx) / f.intrinsics.fx, (v - f.intrinsics.cy) / f.intrinsics.fy, np.ones(len(u))], 1
        )
        world = transform_points(f.T_world_cam, rays * f.depth_m[v, u, None])
        X = mat.material_coords(env.sim.data, world, f.segmentation[v, u])
        # the file's own mesh, in the rest frame (z up, standing on z = 0): the pixels lie on it
        dist = np.abs(mat.rest_sdf(X))
        assert np.median(dist) < 1.5e-3, cam
    rig.close()
    assert seen > 200
    t = template_from_material(mat, 256)
    outward = ((t.points_m - t.points_m.mean(0)) * t.normals).sum(1) > 0
    assert outward.mean() > 0.8  # face normals, turned into the rest frame, point out of the duck
    rest = trimesh.load(home / "objects" / "duck" / "visual.obj", force="mesh")
    assert abs(rest.bounds[0, 2]) < 1e-6  # it stands on z = 0


@pytest.mark.parametrize("task", ["place-duck-in-bowl", "place-duck-on-plate"])
def test_the_oracle_solves_both_generic_tasks_and_the_referee_says_so(home, task):
    from dualmanip.sim.oracle import run_oracle

    env = TaskEnv(task, "static", EnvConfig(render=False))
    result = run_oracle(env, 0)
    assert result.success, result.reason
    env.close()


def test_the_duck_is_dragged_by_the_single_change(home):
    env = _duck_env("single-change")
    start = env.task_state().pos("obj_duck")
    env.perturber.start_at(0.5)
    for _ in range(int(4.0 / env.sim.rates.control_dt_s)):
        env.step(None)
    assert env.perturber.happened
    assert np.linalg.norm(env.task_state().pos("obj_duck")[:2] - start[:2]) > 0.03


def test_a_tiny_training_run_writes_a_resumable_checkpoint_for_the_duck(home, tmp_path):
    from dualmanip.geometric.checkpoint import default_path, load_checkpoint
    from dualmanip.geometric.training.dataset import DatasetConfig
    from dualmanip.geometric.training.train import TrainConfig, train

    cfg = TrainConfig(steps=3, save_every=2, batch_pairs=2, dataset=DatasetConfig(frames=6, frames_per_layout=3))
    data = store.data_root(store.load_object("duck"))
    assert str(home) in str(data)
    ck = train("place-duck-in-bowl", default_path("duck"), cfg, data_root=data)
    assert default_path("duck") == store.checkpoint_path("duck") and default_path("duck").exists()
    assert ck.step == 3 and np.isfinite(ck.metrics["loss"])
    again = train("place-duck-in-bowl", default_path("duck"), cfg, data_root=data)  # resumes: nothing left to do
    assert again.step == 3
    loaded = load_checkpoint(default_path("duck"), expect_object="duck")
    assert loaded.template.points_m.shape == (1024, 3)
    assert os.path.isdir(data)


def test_a_task_plugin_is_found_through_the_entry_point_and_solved(home, monkeypatch):
    """docs/examples/duck_in_bucket.py, declared as a ``dualmanip.tasks`` entry point, is a task like any."""
    import importlib.metadata as md
    import sys

    from dualmanip.sim.oracle import run_oracle
    from dualmanip.sim.tasks import registry

    examples = Path(__file__).resolve().parent.parent / "docs" / "examples"
    monkeypatch.syspath_prepend(str(examples))
    ep = md.EntryPoint(name="duck_in_bucket", value="duck_in_bucket", group="dualmanip.tasks")
    monkeypatch.setattr(md, "entry_points", lambda group=None: [ep] if group == "dualmanip.tasks" else [])
    monkeypatch.setattr(registry, "_PLUGINS_LOADED", False)
    monkeypatch.delitem(registry.TASKS, "duck-in-bucket", raising=False)
    monkeypatch.delitem(sys.modules, "duck_in_bucket", raising=False)
    assert "duck-in-bucket" in all_task_names()
    result = run_oracle(TaskEnv("duck-in-bucket", "static", EnvConfig(render=False)), 0)
    assert result.success, result.reason
    monkeypatch.delitem(registry.TASKS, "duck-in-bucket")


def test_a_plugin_that_fails_to_import_is_one_clear_error(monkeypatch):
    import importlib.metadata as md

    from dualmanip.sim.tasks import registry

    ep = md.EntryPoint(name="broken", value="no_such_module_here", group="dualmanip.tasks")
    monkeypatch.setattr(md, "entry_points", lambda group=None: [ep])
    monkeypatch.setattr(registry, "_PLUGINS_LOADED", False)
    with pytest.raises(ConfigError, match="task plugin 'broken'"):
        all_task_names()


def test_a_category_network_trains_on_two_instances_and_loads_for_a_third_with_its_own_template(home, tmp_path):
    from dualmanip.geometric.checkpoint import CheckpointError, load_checkpoint
    from dualmanip.geometric.training.dataset import DatasetConfig
    from dualmanip.geometric.training.train import TrainConfig, train

    add_object(LEGO, "brick", PrepareOptions(scale=0.1, collision="hull"))
    add_object(
        DATA / "random_urdfs" / "003" / "003.obj", "shape3", PrepareOptions(scale=0.015, up="stable", collision="hull")
    )
    cfg = TrainConfig(steps=2, save_every=2, batch_pairs=1, dataset=DatasetConfig(frames=8, frames_per_layout=4))
    tasks = ["place-duck-in-bowl", "place-brick-in-bowl"]
    roots = [store.data_root(store.load_object(n)) for n in ("duck", "brick")]
    path = tmp_path / "category_toys.pt"
    ck = train(tasks, path, cfg, data_root=roots, category="toys")
    assert ck.extra == {"category": "toys", "tasks": tasks, "instances": ["duck", "brick"]}
    unseen = load_checkpoint(path, expect_object="shape3")  # not trained on: its own mesh gives the template
    assert unseen.object == "shape3"
    rest = trimesh.load(store.load_object("shape3").folder / "visual.obj", force="mesh")
    assert np.all(unseen.template.points_m >= rest.bounds[0] - 1e-6) and np.all(
        unseen.template.points_m <= rest.bounds[1] + 1e-6
    )
    with pytest.raises(CheckpointError, match="needs its own mesh"):
        load_checkpoint(path, expect_object="block fish")  # a built-in object has no mesh file to sample
    with pytest.raises(ValueError, match="category"):
        train(tasks, tmp_path / "x.pt", cfg, data_root=roots)
    store.remove_object("brick")
    store.remove_object("shape3")


def test_coacd_splits_a_concave_mesh_into_convex_parts_that_cover_it(tmp_path, monkeypatch):
    from dualmanip.objects.prepare import convex_parts, load_mesh, rest_mesh

    opts = PrepareOptions(scale=0.015, up="stable")
    mesh = rest_mesh(load_mesh(DATA / "random_urdfs" / "009" / "009.obj"), opts)
    parts = convex_parts(mesh, opts)
    assert len(parts) >= 1 and all(p.is_convex and p.is_watertight for p in parts)
    lo = np.min([p.bounds[0] for p in parts], axis=0)
    hi = np.max([p.bounds[1] for p in parts], axis=0)
    np.testing.assert_allclose(lo, mesh.bounds[0], atol=3e-3)  # together they span the object, within 3 mm
    np.testing.assert_allclose(hi, mesh.bounds[1], atol=3e-3)


def test_a_near_symmetric_bar_is_flagged_and_the_duck_is_not(tmp_path, monkeypatch):
    """shape009 (a bar the category network matched end for end) matches itself turned half a turn."""
    from dualmanip.objects.prepare import SELF_MATCH_WARN_M, load_mesh, rest_mesh, self_match_m

    bar = rest_mesh(load_mesh(DATA / "random_urdfs" / "009" / "009.obj"), PrepareOptions(scale=0.015, up="stable"))
    duck = rest_mesh(load_mesh(DUCK), FAST)
    assert min(self_match_m(bar)) < SELF_MATCH_WARN_M
    assert min(self_match_m(duck)) > SELF_MATCH_WARN_M
