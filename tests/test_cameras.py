"""Cameras: rendering, poses, back-projection against known geometry, and the stereo depth noise model."""

from __future__ import annotations

import copy
import threading

import mujoco
import numpy as np
import pytest

from dualmanip.errors import DualManipError, InvalidInputError, UnknownNameError
from dualmanip.geometry import invert_T
from dualmanip.pointcloud import backproject, fuse
from dualmanip.sim.cameras import CameraRig, camera_pose, intrinsics_from_fovy
from dualmanip.sim.deferred import DeferredFrame, carries_ids, without_segmentation
from dualmanip.sim.depth_noise import StereoDepthNoise
from dualmanip.sim.world import SceneExtras, build_world_xml, home_qpos_prefix
from dualmanip.types import CameraFrame

BALL_CENTRE_M = np.array([0.55, 0.15, 0.05])
BALL_RADIUS_M = 0.05


@pytest.fixture(scope="module")
def scene() -> tuple[mujoco.MjModel, mujoco.MjData]:
    ball = (
        f'<geom name="ball" type="sphere" size="{BALL_RADIUS_M}" pos="{" ".join(map(str, BALL_CENTRE_M))}"'
        ' rgba="0.2 0.6 0.9 1" contype="0" conaffinity="0"/>'
    )
    model = mujoco.MjModel.from_xml_string(build_world_xml(extras=SceneExtras(worldbody=ball)))
    data = mujoco.MjData(model)
    data.qpos[:9] = home_qpos_prefix()
    mujoco.mj_forward(model, data)
    return model, data


@pytest.fixture(scope="module")
def rig(scene):
    with CameraRig(scene[0]) as r:
        yield r


@pytest.fixture(scope="module")
def frames(rig, scene) -> dict[str, CameraFrame]:
    return rig.render_all(scene[1])


def _geom(model: mujoco.MjModel, name: str) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)


def test_render_all_shapes_and_dtypes(frames, scene):
    assert set(frames) == {"wrist", "fixed"}
    for name, f in frames.items():
        assert f.camera == name and f.time_s == scene[1].time
        assert f.rgb.shape == (240, 320, 3) and f.rgb.dtype == np.uint8
        assert f.depth_m.shape == (240, 320) and f.depth_m.dtype == np.float32
        assert f.segmentation.shape == (240, 320) and f.segmentation.dtype == np.int32
        assert f.rgb.std() > 5  # an actual picture, not a blank buffer
        # background pixels carry no depth, and every pixel with depth belongs to a geom
        assert np.all(f.depth_m[f.segmentation < 0] == 0)
        assert np.all(f.segmentation[f.depth_m > 0] >= 0)


def test_table_plane_backprojects_flat(frames, scene):
    """Also proves depth is z-depth: ray distance would bend an oblique plane by centimetres at the edges."""
    frame = frames["fixed"]
    table = frame.segmentation == _geom(scene[0], "table")
    cloud = backproject(frame, table)
    assert len(cloud) > 20_000
    rows, cols = np.nonzero(table & (frame.depth_m > 0))
    assert cols.min() < 20 and cols.max() > 300 and rows.max() > 220  # covers the image out to its edges
    assert np.abs(cloud.points_world_m[:, 2]).max() < 1e-3


@pytest.mark.parametrize("camera", ["fixed", "wrist"])
def test_sphere_points_lie_on_sphere(frames, scene, camera):
    frame = frames[camera]
    ball = frame.segmentation == _geom(scene[0], "ball")
    cloud = backproject(frame, ball)
    assert len(cloud) > 100
    assert np.all(cloud.geom_ids == _geom(scene[0], "ball"))
    dist = np.linalg.norm(cloud.points_world_m - BALL_CENTRE_M, axis=1)
    assert np.abs(dist - BALL_RADIUS_M).max() < 1e-3


@pytest.mark.parametrize("camera", ["fixed", "wrist"])
def test_projecting_sphere_centre_lands_on_sphere(frames, scene, camera):
    frame = frames[camera]
    p_cam = invert_T(frame.T_world_cam) @ np.append(BALL_CENTRE_M, 1.0)
    assert p_cam[2] > 0  # in front of the camera (OpenCV: +z forward)
    u, v, _ = frame.intrinsics.K @ (p_cam[:3] / p_cam[2])
    assert frame.segmentation[int(round(v)), int(round(u))] == _geom(scene[0], "ball")


def test_camera_pose_is_opencv_and_matches_frame(frames, scene):
    T = camera_pose(*scene, "fixed")
    np.testing.assert_allclose(T, frames["fixed"].T_world_cam)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    # The fixed camera is elevated and looks down at the table: optical axis (+z) points down, image
    # "down" (+y) points down too, and it looks back towards the robot (-x).
    assert T[2, 2] < 0 and T[2, 1] < 0 and T[0, 2] < 0


def test_unknown_camera_suggests_near_miss(rig, scene):
    with pytest.raises(UnknownNameError, match="Did you mean 'wrist'"):
        rig.render(scene[1], "wirst")
    with pytest.raises(UnknownNameError, match="wrist"):
        CameraRig(scene[0], cameras=("wirst",))


def test_noise_needs_rng_and_is_reproducible_through_rig(rig, scene):
    noise = StereoDepthNoise()
    with pytest.raises(InvalidInputError, match="rng"):
        rig.render(scene[1], "fixed", noise=noise)
    a = rig.render(scene[1], "fixed", noise=noise, rng=np.random.default_rng(3)).depth_m
    b = rig.render(scene[1], "fixed", noise=noise, rng=np.random.default_rng(3)).depth_m
    np.testing.assert_array_equal(a, b)


def test_closed_rig_refuses_to_render(scene):
    rig = CameraRig(scene[0], width_px=64, height_px=48, cameras=("fixed",))
    rig.close()
    rig.close()
    with pytest.raises(DualManipError, match="closed"):
        rig.render(scene[1], "fixed")


def test_intrinsics_from_fovy():
    intr = intrinsics_from_fovy(90.0, 320, 240)
    assert intr.fy == pytest.approx(120.0) and intr.fx == intr.fy
    assert (intr.cx, intr.cy) == (159.5, 119.5)
    with pytest.raises(InvalidInputError):
        intrinsics_from_fovy(0.0, 320, 240)


def _flat_frame(depth_m: float = 1.0, T_world_cam: np.ndarray | None = None) -> CameraFrame:
    h, w = 24, 32
    seg = np.arange(h * w, dtype=np.int32).reshape(h, w)
    return CameraFrame(
        camera="synthetic",
        time_s=0.0,
        rgb=np.zeros((h, w, 3), np.uint8),
        depth_m=np.full((h, w), depth_m, np.float32),
        segmentation=seg,
        intrinsics=intrinsics_from_fovy(60.0, w, h),
        T_world_cam=np.eye(4) if T_world_cam is None else T_world_cam,
    )


def test_backproject_mask_selects_only_masked_pixels():
    frame = _flat_frame()
    mask = np.zeros((24, 32), bool)
    mask[5:9, 10:20] = True
    mask[6, 12] = False
    cloud = backproject(frame, mask)
    assert len(cloud) == mask.sum()
    np.testing.assert_array_equal(np.sort(cloud.geom_ids), np.sort(frame.segmentation[mask]))
    np.testing.assert_allclose(cloud.points_world_m[:, 2], 1.0)
    # the pixel at the principal point ray would be x = y = 0; masked pixels are right of / below it
    intr = frame.intrinsics
    np.testing.assert_allclose(cloud.points_world_m[:, 0].min(), (10 - intr.cx) / intr.fx)
    assert len(backproject(frame, stride=2)) == 12 * 16


def test_backproject_skips_invalid_depth_and_checks_inputs():
    frame = _flat_frame()
    frame.depth_m[0, :] = 0.0
    frame.depth_m[1, :] = np.nan
    assert len(backproject(frame)) == 22 * 32
    bad_T = np.eye(4)
    bad_T[0, 3] = np.nan
    with pytest.raises(InvalidInputError, match="T_world_cam"):
        backproject(_flat_frame(T_world_cam=bad_T))
    with pytest.raises(InvalidInputError, match="mask shape"):
        backproject(frame, np.ones((24, 31), bool))


def test_fuse_concatenates():
    a, b = backproject(_flat_frame(1.0)), backproject(_flat_frame(2.0))
    fused = fuse([a, b])
    assert len(fused) == len(a) + len(b)
    np.testing.assert_array_equal(fused.geom_ids[: len(a)], a.geom_ids)
    assert len(fuse([])) == 0


# ---- stereo depth noise -------------------------------------------------------------------------------

FX_PX = 230.0


def test_noise_same_seed_same_output_different_seed_different():
    depth = np.repeat(np.linspace(0.5, 2.0, 120, dtype=np.float32)[:, None], 160, axis=1)  # a smooth slope
    noise = StereoDepthNoise()
    a = noise.apply(depth, FX_PX, np.random.default_rng(7))
    b = noise.apply(depth, FX_PX, np.random.default_rng(7))
    c = noise.apply(depth, FX_PX, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.dtype == np.float32 and a is not depth
    assert 0.9 < (a > 0).mean() < 1.0  # mostly valid, a few holes


def test_noise_off_returns_input():
    depth = np.random.default_rng(0).uniform(0.1, 5.0, (60, 80)).astype(np.float32)
    depth[::7, ::5] = 0.0
    out = StereoDepthNoise.off().apply(depth, FX_PX, np.random.default_rng(0))
    np.testing.assert_array_equal(out, depth)


def test_noise_std_grows_with_depth_squared():
    noise = StereoDepthNoise(dropout_prob=0.0)
    stds = []
    for z in (0.5, 2.0):
        depth = np.full((200, 200), z, np.float32)
        out = noise.apply(depth, FX_PX, np.random.default_rng(1))
        assert (out > 0).all()  # a flat wall inside the range: no holes without random dropout
        err = out.astype(np.float64) - z
        assert abs(err.mean()) < 0.1 * err.std() + 1e-6
        stds.append(err.std())
        assert err.std() == pytest.approx(float(noise.sigma_z_m(z, FX_PX)), rel=0.1)
    assert stds[1] / stds[0] == pytest.approx(16.0, rel=0.2)


def test_noise_range_limits_and_random_dropout():
    depth = np.full((100, 100), 1.0, np.float32)
    depth[:10] = 0.2  # closer than the ZED 2i's 0.3 m minimum
    out = StereoDepthNoise(dropout_prob=0.05).apply(depth, FX_PX, np.random.default_rng(2))
    assert (out[:10] == 0).all()
    hole_fraction = (out[20:] == 0).mean()
    assert 0.03 < hole_fraction < 0.07


def test_noise_occlusion_shadow_left_of_foreground():
    """A 1 m box in front of a 2 m wall hides a band fx*b*(1/1 - 1/2) ≈ 13.8 px wide from the right camera."""
    depth = np.full((40, 200), 2.0, np.float32)
    depth[:, 100:150] = 1.0
    noise = StereoDepthNoise(disparity_sigma_px=0.0, dropout_prob=0.0)
    out = noise.apply(depth, FX_PX, np.random.default_rng(0))
    shadow_px = FX_PX * noise.baseline_m * (1 / 1.0 - 1 / 2.0)
    assert (out[:, 100 - int(shadow_px) : 100] == 0).all()  # the occlusion shadow (plus the jump band)
    assert (out[:, : 100 - int(np.ceil(shadow_px)) - 1] > 0).all()  # the wall further left is seen
    assert (out[:, 101:149] > 0).all() and (out[:, 151:] > 0).all()  # right of the box: both cameras see it
    assert (out[:, 149:151] == 0).all()  # the mixed-pixel band on the box's right edge


def test_background_has_id_minus_one_and_no_depth():
    from dualmanip.sim.cameras import CameraRig
    from dualmanip.sim.simulation import Simulation

    sim = Simulation()
    sim.data.qpos[:7] = 0.0  # arm straight up: the wrist camera looks at the sky
    mujoco.mj_forward(sim.model, sim.data)
    with CameraRig(sim.model, shadows=False) as rig:
        f = rig.render(sim.data, "wrist")
    sky = f.segmentation == -1
    assert sky.mean() > 0.5
    assert np.all(f.depth_m[sky] == 0)


@pytest.mark.parametrize("camera", ["fixed", "wrist"])
def test_depth_read_from_the_segmentation_pass_equals_a_depth_pass(rig, scene, camera):
    """The rig reads depth from its segmentation pass instead of rendering a depth pass: same pixels."""
    from dualmanip.sim.cameras import segmentation_and_depth

    model, data = scene
    renderer = rig._open_renderer()
    renderer.update_scene(data, camera=rig._ids[camera], scene_option=rig._option)
    seg, depth = segmentation_and_depth(renderer, model)
    renderer.enable_depth_rendering()
    depth_pass = renderer.render()
    renderer.disable_depth_rendering()
    renderer.enable_segmentation_rendering()
    seg_pass = renderer.render()
    renderer.disable_segmentation_rendering()
    assert depth.dtype == depth_pass.dtype == np.float32
    assert (seg == seg_pass).all()
    assert (seg[..., 0] >= 0).any() and (depth > 0).all()
    np.testing.assert_array_equal(depth, depth_pass)


def test_a_deferred_frame_draws_the_eager_frame_of_its_own_time_and_only_what_is_read(scene):
    model, data = scene
    moved = mujoco.MjData(model)
    moved.qpos[:] = data.qpos
    mujoco.mj_forward(model, moved)
    noise = StereoDepthNoise()
    with CameraRig(model, cameras=("fixed", "wrist")) as rig:
        eager = rig.render(moved, "wrist", noise=noise, rng=np.random.default_rng(5))
        deferred = rig.capture(copy.copy(moved), "wrist", noise=noise, rng=np.random.default_rng(5))
        moved.qpos[0] += 0.4  # the arm (and the wrist camera) move on before anyone reads the frame
        mujoco.mj_forward(model, moved)
        later = rig.render(moved, "wrist")
        assert not np.array_equal(later.rgb, eager.rgb)
        stripped = without_segmentation(deferred)
        assert isinstance(stripped, DeferredFrame) and stripped.segmentation is None
        assert carries_ids(deferred) and not carries_ids(stripped)
        assert deferred.drawn == (False, False)  # stripping and asking drew nothing
        np.testing.assert_array_equal(stripped.depth_m, eager.depth_m)  # the noise drawn at capture
        assert deferred.drawn == (False, True)
        np.testing.assert_array_equal(deferred.segmentation, eager.segmentation)
        np.testing.assert_array_equal(deferred.rgb, eager.rgb)
        assert deferred.drawn == (True, True)
        copied = copy.copy(stripped)
        assert "_capture" not in copied.__dict__ and copied.segmentation is None
        np.testing.assert_array_equal(copied.rgb, eager.rgb)


def test_noise_drawn_ahead_is_the_noise_drawn_in_place():
    depth = np.full((24, 32), 0.8, np.float32)
    depth[5:15, 8:20] = 0.5
    noise = StereoDepthNoise()
    a = noise.apply(depth, 40.0, np.random.default_rng(2))
    draws = noise.draw(depth.shape, np.random.default_rng(2))
    np.testing.assert_array_equal(noise.apply(depth, 40.0, draws=draws), a)
    with pytest.raises(InvalidInputError, match="shape"):
        noise.apply(depth[:10], 40.0, draws=draws)
    with pytest.raises(InvalidInputError, match="rng"):
        noise.apply(depth, 40.0)


def test_a_deferred_frame_refuses_other_threads_and_closed_rigs(scene):
    model, data = scene
    rig = CameraRig(model, width_px=64, height_px=48, cameras=("fixed",))
    frame = rig.capture(copy.copy(data), "fixed")
    errors: list[BaseException] = []

    def read() -> None:
        try:
            _ = frame.depth_m
        except BaseException as exc:
            errors.append(exc)

    worker = threading.Thread(target=read)
    worker.start()
    worker.join()
    assert len(errors) == 1 and isinstance(errors[0], DualManipError) and "thread" in str(errors[0])
    closed = rig.capture(copy.copy(data), "fixed")
    rig.close()
    with pytest.raises(DualManipError, match="closed"):
        _ = closed.rgb
