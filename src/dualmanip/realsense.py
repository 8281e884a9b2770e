"""An Intel RealSense D400-series camera behind :class:`~dualmanip.runtime.cell.Camera`.

Install with ``pip install 'dualmanip[realsense]'`` (``pyrealsense2``; on Linux it needs ``libusb-1.0``).
The camera streams 16-bit depth and RGB at the calibrated resolution, registers the depth to the colour
image (``rs.align``), scales it to metres by the device's depth unit and poses it from the cell file:
fixed (``T_world_cam``) or on the hand (``T_tcp_cam`` times the TCP pose from the measured joints, which
``pose_tcp`` supplies). The intrinsics are the calibration file's; the driver's are checked against them
only for size. A frame is stamped with the cell's clock when it is taken off the device.

Anything with ``poll_for_frames()`` can feed it: the SDK's ``rs.pipeline`` (:meth:`RealSenseCamera.open`),
or an ``rs.syncer`` fed by a software device or a recorded ``.bag`` played back by the SDK.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from dualmanip.calibration import CameraCalibration
from dualmanip.errors import ConfigError, InvalidInputError
from dualmanip.types import CameraFrame, FloatArray


class FrameQueue(Protocol):
    def poll_for_frames(self) -> Any: ...


def _sdk() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # not installed, or installed without its libusb
        raise ConfigError(
            f"the RealSense camera needs pyrealsense2: pip install 'dualmanip[realsense]' ({exc})"
        ) from exc
    return rs


class RealSenseCamera:
    """One RealSense camera of the cell, by the calibration file's name for it (``wrist``, ``fixed``)."""

    def __init__(
        self,
        calibration: CameraCalibration,
        frames: FrameQueue,
        *,
        depth_scale_m: float,
        pose_tcp: Callable[[], FloatArray | None] = lambda: None,
        clock: Callable[[], float] = time.monotonic,
        stop: Callable[[], None] | None = None,
    ) -> None:
        if not (depth_scale_m > 0 and np.isfinite(depth_scale_m)):
            raise ConfigError(f"camera {calibration.name!r}: depth unit {depth_scale_m} m is not a positive number")
        rs = _sdk()
        self.name = calibration.name
        self.calibration, self._frames, self.depth_scale_m = calibration, frames, float(depth_scale_m)
        self._pose_tcp, self._clock, self._stop = pose_tcp, clock, stop
        self._align = rs.align(rs.stream.color)
        self._rgb_formats = {rs.format.rgb8: False, rs.format.bgr8: True}
        self._last: CameraFrame | None = None

    @classmethod
    def open(
        cls,
        calibration: CameraCalibration,
        *,
        serial: str | None = None,
        fps: int = 30,
        pose_tcp: Callable[[], FloatArray | None] = lambda: None,
        clock: Callable[[], float] = time.monotonic,
    ) -> RealSenseCamera:
        """Start the device (``serial``: which one, when several are plugged in) at the calibrated size."""
        rs = _sdk()
        k = calibration.intrinsics
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.depth, k.width_px, k.height_px, rs.format.z16, fps)
        cfg.enable_stream(rs.stream.color, k.width_px, k.height_px, rs.format.rgb8, fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as exc:  # no device, a busy one, or a mode it does not stream
            which = f"serial {serial}" if serial else "any serial"
            raise ConfigError(
                f"camera {calibration.name!r}: no RealSense ({which}) streams {k.width_px}x{k.height_px} depth "
                f"and colour at {fps} Hz: {exc}"
            ) from exc
        scale = profile.get_device().first_depth_sensor().get_depth_scale()
        return cls(calibration, pipe, depth_scale_m=scale, pose_tcp=pose_tcp, clock=clock, stop=pipe.stop)

    def frame(self) -> CameraFrame | None:
        """The newest whole frame (older ones waiting in the queue are dropped), the last one when none is
        new, or None before the first."""
        newest = None
        while fs := self._frames.poll_for_frames():
            if fs.get_depth_frame() and fs.get_color_frame():  # a set missing a stream (the first) is skipped
                newest = fs
        if newest is None:
            return self._last
        t_s = self._clock()
        aligned = self._align.process(newest)
        depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
        fmt = color.get_profile().format()
        if fmt not in self._rgb_formats:
            raise InvalidInputError(f"camera {self.name!r}: colour format {fmt} is not rgb8 or bgr8")
        rgb = np.asanyarray(color.get_data())
        rgb = np.ascontiguousarray(rgb[..., ::-1] if self._rgb_formats[fmt] else rgb, dtype=np.uint8)
        depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(self.depth_scale_m)
        T_tcp = self._pose_tcp() if self.calibration.eye_in_hand else None
        self._last = self.calibration.frame(t_s, rgb, depth_m, T_tcp)
        return self._last

    def close(self) -> None:
        if self._stop is not None:
            self._stop()
            self._stop = None
