"""Segmentation and interaction grounding: masks from the oracle segmenter, the SAM 3 and Sofar backends' clear
errors, robust frames on synthetic points, and — over every registered task — grounded points on the intended
region (ground truth from TaskState, in the test only)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from dualmanip.errors import ConfigError, InvalidInputError, UnknownNameError
from dualmanip.geometry import invert_T, yaw_matrix
from dualmanip.semantic.embedded_planner import EmbeddedPlanner
from dualmanip.semantic.grounding import (
    GeometricOrientation,
    GroundingError,
    SofarOrientation,
    fit_circle,
    get_orientation,
    ground,
    largest_cluster,
    region_frame,
)
from dualmanip.semantic.segmentation import Mask, Sam3Segmenter, get_segmenter, object_cloud, prompt_for, resolve_prompt
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.oracle_segmenter import OracleSegmenter
from dualmanip.sim.tasks.registry import all_task_names


# -- backends that are not installed here ---------------------------------------------------------------------
def test_sam3_without_weights_says_what_to_configure(monkeypatch):
    monkeypatch.delenv("DUALMANIP_SAM3_PATH", raising=False)
    with pytest.raises(ConfigError, match="DUALMANIP_SAM3_PATH"):
        get_segmenter("sam3")


def test_sam3_with_weights_but_no_transformers_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setenv("DUALMANIP_SAM3_PATH", str(tmp_path))
    with pytest.raises(ConfigError, match="transformers"):
        Sam3Segmenter()
    with pytest.raises(ConfigError, match="does not exist"):
        Sam3Segmenter(tmp_path / "missing")


def test_sofar_adaptor_says_it_needs_sofar():
    with pytest.raises(ConfigError, match="Sofar"):
        get_orientation("sofar")
    with pytest.raises(ConfigError, match="Sofar"):
        SofarOrientation()
    with pytest.raises(UnknownNameError, match="did you mean|Did you mean"):
        get_segmenter("oracel")


# -- robust frames on synthetic points ------------------------------------------------------------------------
def _rect(w: float, h: float, yaw: float, n: int = 40) -> np.ndarray:
    g = np.stack(np.meshgrid(np.linspace(-w, w, n), np.linspace(-h, h, n), [0.0]), -1).reshape(-1, 3)
    return g @ yaw_matrix(yaw).T + np.array([0.4, -0.1, 0.02])


@pytest.mark.parametrize("yaw", [0.0, 0.3, -1.2])
def test_region_frame_orients_a_square_seat_where_pca_cannot(yaw):
    f = region_frame(_rect(0.06, 0.06, yaw))
    np.testing.assert_allclose(f.centre_world_m, [0.4, -0.1, 0.02], atol=1e-9)
    np.testing.assert_allclose(f.axes_world[:, 2], [0, 0, 1], atol=1e-9)  # a surface: its normal, signed up
    a = np.arctan2(f.axes_world[1, 0], f.axes_world[0, 0])
    assert abs(((a - yaw) + np.pi / 4) % (np.pi / 2) - np.pi / 4) < np.deg2rad(0.3)
    assert abs(np.linalg.det(f.axes_world) - 1.0) < 1e-9


def test_geometric_orientation_gives_an_axis_for_slots_and_a_normal_for_seats():
    pts = _rect(0.07, 0.004, 0.5)
    est = GeometricOrientation()
    along = est.orient(pts, "the slot's groove between the rails")
    assert abs(along @ (yaw_matrix(0.5) @ [1, 0, 0])) > 0.999
    np.testing.assert_allclose(est.orient(_rect(0.06, 0.05, 0.0), "the square seat"), [0, 0, 1], atol=1e-9)


def test_fit_circle_recovers_a_rim_from_a_partial_arc():
    a = np.linspace(-0.5, 2.0, 60)  # 143 degrees of a 10 cm rim
    xy = np.stack([0.6 + 0.1 * np.cos(a), -0.2 + 0.1 * np.sin(a)], 1)
    c, r = fit_circle(xy)
    np.testing.assert_allclose(c, [0.6, -0.2], atol=1e-9)
    assert r == pytest.approx(0.1)


def test_largest_cluster_drops_a_detached_part():
    main = _rect(0.05, 0.004, 0.0, 30)
    post = main[:50] + np.array([0.12, 0.0, 0.02])
    keep = largest_cluster(np.concatenate([main, post]), 0.004, planar=True)
    assert keep[: len(main)].all() and not keep[len(main) :].any()


def test_region_frame_refuses_too_few_or_bad_points():
    with pytest.raises(GroundingError):
        region_frame(np.zeros((3, 3)))
    with pytest.raises(GroundingError):
        region_frame(np.full((30, 3), np.nan))


# -- the oracle segmenter and grounding over every registered task ----------------------------------------------
@pytest.fixture(scope="module")
def scenes():
    """Seed 0 of every task, rendered: (env, first observation)."""
    out = {}
    for name in all_task_names():
        env = TaskEnv(name, "static", EnvConfig())
        obs, _ = env.reset(0)
        out[name] = (env, obs)
    yield out
    for env, _ in out.values():
        env.close()


def _aabb_in_body(model: mujoco.MjModel, data: mujoco.MjData, body_ids: list[int], T_world_body: np.ndarray):
    """Ground truth: a box (in ``T_world_body``'s frame) around the geoms of ``body_ids`` now (their bounding
    spheres)."""
    T_bw = invert_T(T_world_body)
    corners = []
    for g in np.flatnonzero(np.isin(model.geom_bodyid, body_ids)):
        p, h = data.geom_xpos[g], model.geom_rbound[g]
        for s in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).T.reshape(-1, 3):
            corners.append(T_bw[:3, :3] @ (p + s * h) + T_bw[:3, 3])
    c = np.array(corners)
    return c.min(0), c.max(0)


def test_grounded_points_lie_on_the_intended_region_in_every_task(scenes):
    for name, (env, obs) in scenes.items():
        cat = env.task.catalogue()
        seg = OracleSegmenter(env.sim.model, env.sim.data, cat)
        state = env.task_state()  # ground truth, for this check only
        plan = EmbeddedPlanner().plan(env.task.instruction, cat)
        refs = [plan.stages[0].active] + [p for s in plan.stages for p in s.passive]
        for ref in refs:
            g = ground(obs.frames, seg, prompt_for(ref), description=ref.description)
            assert g.n_points >= 15 and g.camera_count >= 1, (name, ref)
            assert abs(np.linalg.norm(g.direction_world) - 1.0) < 1e-9
            region = cat.get(ref.name).region(ref.region)
            T_body = state.T_world(region.bodies[0])
            p_body = invert_T(T_body)[:3, :3] @ g.point_world_m + invert_T(T_body)[:3, 3]
            if region.local_box is not None:
                centre, half = (np.asarray(v) for v in region.local_box)
                lo, hi = centre - half, centre + half
            else:
                ids = [state.body_id(b) for b in region.bodies]
                lo, hi = _aabb_in_body(env.sim.model, env.sim.data, ids, T_body)
            margin = 0.01
            assert np.all(p_body >= lo - margin) and np.all(p_body <= hi + margin), (name, ref.region, p_body, lo, hi)
            # The point is nearer its own region than any other region of the same object.
            others = [r for r in cat.get(ref.name).regions if r.name != ref.region and r.local_box is not None]
            for r in others:
                if region.local_box is not None and r.bodies[0] == region.bodies[0]:
                    own = np.linalg.norm(p_body - np.asarray(region.local_box[0]))
                    assert own < np.linalg.norm(p_body - np.asarray(r.local_box[0])), (name, ref.region, r.name)


def test_oracle_masks_follow_geom_ids_and_region_boxes(scenes):
    env, obs = scenes["block-placement"]
    cat = env.task.catalogue()
    seg = OracleSegmenter(env.sim.model, env.sim.data, cat)
    frame = obs.frames["wrist"]
    whole = seg.segment(frame, "fish")  # an alias
    assert isinstance(whole, Mask) and whole.label == "block fish" and whole.score == 1.0
    fish = env.sim.model.geom_bodyid[np.clip(frame.segmentation, 0, None)] == env.task_state().body_id("fish")
    np.testing.assert_array_equal(whole.mask, fish & (frame.segmentation >= 0))
    parts = [seg.segment(frame, f"block fish: {r}").mask for r in ("body", "head", "tail")]
    assert all(p.any() for p in parts)
    for p in parts:
        assert not (p & ~whole.mask).any()  # a region is part of its object
    assert not (parts[1] & parts[2]).any()  # head and tail boxes do not overlap
    by_description = seg.segment(frame, "bucket: the open top of the bucket")
    assert by_description.label == "bucket: opening" and by_description.mask.any()
    cloud = object_cloud(obs.frames, seg, "bucket")
    assert len(cloud) > 1000 and np.all(np.isfinite(cloud.points_world_m))
    with pytest.raises(UnknownNameError, match="bucket"):
        resolve_prompt(cat, "buckett")
    with pytest.raises(UnknownNameError, match="opening"):
        resolve_prompt(cat, "bucket: handle")


def test_region_cuts_refuse_stale_frames_and_unseen_regions_fail_clearly(scenes):
    env, obs = scenes["block-placement"]
    seg = OracleSegmenter(env.sim.model, env.sim.data, env.task.catalogue())
    old = dataclasses.replace(obs.frames["wrist"], time_s=obs.time_s - 1.0)
    with pytest.raises(InvalidInputError, match="older than the simulator state"):
        seg.segment(old, "block fish: head")
    seg.segment(old, "block fish")  # whole objects come from the frame's own ids: no state needed
    blind = {k: dataclasses.replace(f, depth_m=np.zeros_like(f.depth_m)) for k, f in obs.frames.items()}
    with pytest.raises(GroundingError, match="not in view"):
        ground(blind, seg, "bucket: opening")


def test_plan_command_prints_the_stages_and_saves_the_annotated_image(tmp_path):
    import json

    import typer
    from typer.testing import CliRunner

    from dualmanip.commands import semantic

    app = typer.Typer()
    semantic.register(app)
    app.command("noop")(lambda: None)  # a second command keeps `plan` a named subcommand
    result = CliRunner().invoke(
        app, ["plan", "--task", "fan-placement", "--seed", "1", "--out", str(tmp_path), "--json"]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert [s["action"] for s in report["stages"]] == ["grasp", "place"]
    place = report["stages"][1]
    assert place["solved"]["satisfied"] and place["solved"]["reachable"]
    assert {g["region"] for g in place["grounded"]} >= {"fan mount: seat"}
    assert any("parallel(active.axis, passive0.axis)" in r for r in place["constraints"]["relations"])
    assert (tmp_path / "plan_fan-placement_1.png").is_file()
    bad = CliRunner().invoke(app, ["plan", "--task", "fan-placement", "--planner", "gpt"])
    assert bad.exit_code != 0


def _grounding(depth_m: float):
    from dualmanip.semantic.grounding import Grounding

    e = np.eye(3)
    return Grounding("x", None, "", np.zeros(3), e[2], 100, 2, e, np.ones(3) * 0.01, depth_m, 0.0, 0.0)


@pytest.mark.parametrize(
    "task, precise",
    [
        ("ram-insertion", True),
        ("gpu-insertion", True),
        ("fan-placement", True),
        ("snake-placement", False),
        ("block-placement", False),
        ("toy-positioning", False),
    ],
)
def test_precision_stages_get_active_perception_and_the_general_tasks_do_not(task, precise):
    from dualmanip.semantic.active_perception import wants_inspection
    from dualmanip.semantic.embedded_planner import EmbeddedPlanner
    from dualmanip.sim.tasks.registry import get_task

    t = get_task(task)
    cat = t.catalogue()
    stage = next(s for s in EmbeddedPlanner().plan(t.instruction, cat).stages if s.action != "grasp")
    depth = 0.005 if task == "fan-placement" else 0.08  # a shallow seat; a deep bowl/bucket
    assert wants_inspection(stage, (_grounding(depth),), cat.get(stage.active.name).kind) == precise
