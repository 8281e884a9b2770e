"""Data that crosses module boundaries: frozen dataclasses of NumPy arrays with frames and units.

Conventions
-----------
* ``T_a_b`` is a 4x4 homogeneous transform taking points in frame ``b`` to frame ``a``
  (``p_a = T_a_b @ p_b``). Frames: ``world`` (table top at z=0, robot base at the origin, x towards
  the table), ``cam`` (OpenCV: x right, y down, z forward), ``tcp`` (gripper tool centre point:
  z = approach, y = finger closing axis).
* Lengths are metres, angles radians, times seconds unless a name says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a ``width_px`` x ``height_px`` image (no distortion)."""

    width_px: int
    height_px: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> FloatArray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class CameraFrame:
    """One RGB-D(-segmentation) frame from a named camera.

    ``rgb``: (H, W, 3) uint8, or None when the colour pass was skipped. ``depth_m``: (H, W) float32 metric z-depth along the optical axis, 0 where
    invalid (no return or dropped by the noise model). ``segmentation``: (H, W) int32 MuJoCo geom id, -1
    for background, on the simulator's own frames only; the frames a method sees carry None (a real camera
    has no such image), and the oracle segmenter turns the simulator's ids into masks.
    """

    camera: str
    time_s: float
    rgb: NDArray[np.uint8] | None
    depth_m: NDArray[np.float32]
    segmentation: NDArray[np.int32] | None
    intrinsics: CameraIntrinsics
    T_world_cam: FloatArray


@dataclass(frozen=True)
class PointCloud:
    """(N, 3) points in the world frame, optional (N, 3) uint8 colours and (N,) source-pixel geom ids."""

    points_world_m: FloatArray
    colors: NDArray[np.uint8] | None = None
    geom_ids: NDArray[np.int32] | None = None

    def __len__(self) -> int:
        return int(self.points_world_m.shape[0])


@dataclass(frozen=True)
class Proprioception:
    """What the robot knows about itself: joint state, commanded gripper state and the measured width.

    ``wrench_tcp``: the wrist's raw force (N) and torque (N m, about the flange) reading, in the TCP's axes,
    untared (it includes the gripper's and the load's weight); None where the robot has no such reading."""

    time_s: float
    q_rad: FloatArray
    dq_rad_s: FloatArray
    T_world_tcp: FloatArray
    gripper_width_m: float
    wrench_tcp: FloatArray | None = None


@dataclass(frozen=True)
class Observation:
    """Everything a method may see at one instant: camera frames and proprioception."""

    time_s: float
    frames: dict[str, CameraFrame] = field(default_factory=dict)
    proprio: Proprioception | None = None
