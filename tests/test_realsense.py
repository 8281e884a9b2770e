"""The RealSense camera against the SDK's own software device: frames pushed through ``rs.syncer``, as a
real device's come through ``rs.pipeline``. Skipped where ``pyrealsense2`` cannot load (it is the
``realsense`` extra, and needs ``libusb-1.0``); the missing-SDK error is checked everywhere."""

import sys

import numpy as np
import pytest

from dualmanip.calibration import CameraCalibration
from dualmanip.errors import ConfigError, InvalidInputError
from dualmanip.geometry import make_T
from dualmanip.types import CameraIntrinsics

W, H = 64, 48
K = CameraIntrinsics(W, H, 50.0, 50.0, W / 2, H / 2)
T_TCP_CAM = make_T(np.eye(3), np.array([0.0, 0.05, 0.02]))


def _calibration(eye_in_hand: bool, width: int = W) -> CameraCalibration:
    k = CameraIntrinsics(width, H, K.fx, K.fy, K.cx, K.cy)
    fixed = make_T(np.eye(3), np.array([1.0, 0.0, 1.0]))
    return CameraCalibration(
        "wrist" if eye_in_hand else "fixed",
        "/cam",
        k,
        "none",
        (0.0,) * 5,
        T_TCP_CAM if eye_in_hand else None,
        None if eye_in_hand else fixed,
    )


class SoftwareRealSense:
    """A software device with a depth (z16, 1 mm units) and a colour sensor feeding one syncer."""

    def __init__(self, rs, color_format):
        self.rs = rs
        self.dev = rs.software_device()
        self.depth_sensor, self.color_sensor = self.dev.add_sensor("Depth"), self.dev.add_sensor("Color")
        intr = rs.intrinsics()
        intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, K.fx, K.fy, K.cx, K.cy
        intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
        self.depth_profile = self._stream(self.depth_sensor, rs.stream.depth, 0, 2, rs.format.z16, intr)
        self.color_profile = self._stream(self.color_sensor, rs.stream.color, 1, 3, color_format, intr)
        self.depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
        same = rs.extrinsics()
        same.rotation, same.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
        self.depth_profile.register_extrinsics_to(self.color_profile, same)
        self.dev.create_matcher(rs.matchers.default)
        self.syncer = rs.syncer()
        for sensor, profile in ((self.depth_sensor, self.depth_profile), (self.color_sensor, self.color_profile)):
            sensor.open(profile)
            sensor.start(self.syncer)
        self.n = 0

    def _stream(self, sensor, kind, uid, bpp, fmt, intr):
        s = self.rs.video_stream()
        s.type, s.index, s.uid, s.width, s.height, s.fps, s.bpp, s.fmt, s.intrinsics = (
            kind,
            0,
            uid,
            W,
            H,
            30,
            bpp,
            fmt,
            intr,
        )
        return sensor.add_video_stream(s)

    def push(self, depth_mm: np.ndarray, rgb: np.ndarray) -> None:
        for sensor, profile, pixels, bpp in (
            (self.depth_sensor, self.depth_profile, depth_mm, 2),
            (self.color_sensor, self.color_profile, rgb, 3),
        ):
            f = self.rs.software_video_frame()
            f.pixels, f.bpp, f.stride, f.timestamp = pixels, bpp, bpp * W, 33.0 * self.n
            f.domain, f.frame_number, f.profile = (
                self.rs.timestamp_domain.hardware_clock,
                self.n,
                profile.as_video_stream_profile(),
            )
            sensor.on_video_frame(f)
        self.n += 1


@pytest.fixture
def rs():
    try:
        import pyrealsense2
    except ImportError as exc:
        pytest.skip(f"pyrealsense2 does not load here: {exc}")
    return pyrealsense2


def _images(depth_mm: int):
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0], rgb[..., 2] = 200, 10
    return np.full((H, W), depth_mm, np.uint16), rgb


def _metric(depth_m, value_m):
    """Every registered pixel at ``value_m``; the SDK's alignment leaves the odd hole (0) on the way."""
    valid = depth_m > 0
    return depth_m.dtype == np.float32 and valid.mean() > 0.9 and np.allclose(depth_m[valid], value_m)


def _wait(cam, *, tries=200):
    import time

    for _ in range(tries):
        if (f := cam.frame()) is not None:
            return f
        time.sleep(0.005)
    raise AssertionError("no frame came through the syncer")


def test_a_frame_is_metric_depth_registered_rgb_the_calibrated_intrinsics_and_the_hand_eye_pose(rs):
    from dualmanip.realsense import RealSenseCamera

    dev = SoftwareRealSense(rs, rs.format.rgb8)
    T_world_tcp = make_T(np.eye(3), np.array([0.5, 0.1, 0.3]))
    cam = RealSenseCamera(
        _calibration(eye_in_hand=True),
        dev.syncer,
        depth_scale_m=0.001,
        pose_tcp=lambda: T_world_tcp,
        clock=lambda: 12.5,
    )
    assert cam.frame() is None  # nothing has arrived yet
    dev.push(*_images(700))  # the syncer's first set has the colour alone: skipped
    dev.push(*_images(800))
    dev.push(*_images(801))  # two whole sets waiting: the newest is taken
    f = _wait(cam)
    assert f.camera == "wrist" and f.time_s == 12.5 and f.segmentation is None
    assert _metric(f.depth_m, 0.801)
    assert f.rgb is not None and tuple(f.rgb[0, 0]) == (200, 0, 10)
    assert f.intrinsics == K
    assert np.allclose(f.T_world_cam, T_world_tcp @ T_TCP_CAM)
    assert cam.frame() is f  # nothing new: the last frame again


def test_bgr_is_turned_to_rgb_and_a_fixed_camera_keeps_its_pose(rs):
    from dualmanip.realsense import RealSenseCamera

    dev = SoftwareRealSense(rs, rs.format.bgr8)
    cal = _calibration(eye_in_hand=False)
    cam = RealSenseCamera(cal, dev.syncer, depth_scale_m=0.001, pose_tcp=lambda: None)
    for mm in (500, 500):
        dev.push(*_images(mm))
    f = _wait(cam)
    assert tuple(f.rgb[0, 0]) == (10, 0, 200) and _metric(f.depth_m, 0.5)
    assert np.allclose(f.T_world_cam, cal.T_world_cam_fixed)


def test_a_stream_that_does_not_match_its_calibration_is_refused_by_name(rs):
    from dualmanip.realsense import RealSenseCamera

    dev = SoftwareRealSense(rs, rs.format.rgb8)
    cam = RealSenseCamera(_calibration(eye_in_hand=False, width=2 * W), dev.syncer, depth_scale_m=0.001)
    for mm in (800, 800):
        dev.push(*_images(mm))
    with pytest.raises(InvalidInputError, match="'fixed'.*do not match its calibrated 128x48"):
        _wait(cam)
    with pytest.raises(ConfigError, match="depth unit"):
        RealSenseCamera(_calibration(eye_in_hand=False), dev.syncer, depth_scale_m=0.0)


def test_without_the_sdk_the_camera_says_how_to_install_it(monkeypatch):
    from dualmanip.realsense import RealSenseCamera

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails as if it were not installed
    with pytest.raises(ConfigError, match=r"pip install 'dualmanip\[realsense\]'"):
        RealSenseCamera.open(_calibration(eye_in_hand=False))
