"""Method-side perception helpers: clouds from camera frames and the shared segmenter's masks.

Everything here uses what a robot has: depth frames, camera poses (calibration), masks from the
segmenter, the robot's own model at its measured joints (to drop its own points, as any robot's
self-filter does, :mod:`~dualmanip.robot.self_filter`) and the table plane, estimated from depth.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from dualmanip.pointcloud import backproject, fuse
from dualmanip.robot.self_filter import SelfFilter
from dualmanip.types import CameraFrame, FloatArray, Proprioception


@dataclass(frozen=True)
class ObjectView:
    """The active object's fused cloud with a per-point flag for the grounded region."""

    points_m: FloatArray  # (N, 3)
    in_region: np.ndarray  # (N,) bool
    time_s: float
    viewpoints_m: FloatArray  # (N, 3) the position of the camera that saw each point (the rig's calibration)
    colors_rgb: np.ndarray | None = None  # (N, 3) uint8 each point's pixel colour; None when a frame has no colour


def object_view(
    frames: Mapping[str, CameraFrame],
    segmenter: object,
    object_prompt: str,
    region_prompt: str | None,
    *,
    colour: bool = True,
) -> ObjectView:
    clouds, flags, views = [], [], []
    t = 0.0
    for f in frames.values():
        m = segmenter.segment(f, object_prompt).mask  # type: ignore[attr-defined]
        r = segmenter.segment(f, region_prompt).mask if region_prompt else m  # type: ignore[attr-defined]
        valid = m & (f.depth_m > 0)
        c = backproject(f, valid, colour=colour)
        clouds.append(c)
        flags.append(r[valid])
        views.append(np.broadcast_to(f.T_world_cam[:3, 3], c.points_world_m.shape))
        t = max(t, f.time_s)
    cloud = fuse(clouds)  # the pixels' colours too, when every frame has a colour image
    return ObjectView(
        cloud.points_world_m,
        np.concatenate(flags) if flags else np.zeros(0, bool),
        t,
        np.concatenate(views) if views else np.zeros((0, 3)),
        cloud.colors if clouds else None,
    )


def scene_cloud(
    frames: Mapping[str, CameraFrame],
    robot: SelfFilter,
    proprio: Proprioception | None,
    *,
    table_z_m: float = 0.0,
    stride: int = 2,
) -> FloatArray:
    """Everything the cameras see above the table top it stands on (``table_z_m``, estimated from depth:
    :func:`table_height`), the robot itself filtered out at its measured joints (``proprio``)."""
    pts = fuse([backproject(f, f.depth_m > 0, stride=stride, colour=False) for f in frames.values()]).points_world_m
    pts = pts[pts[:, 2] > table_z_m + 0.005]
    return pts if proprio is None else pts[~robot.on_robot(pts, proprio)]


def table_height(frames: Mapping[str, CameraFrame], *, bin_m: float = 0.002, window_m: float = 0.4) -> float:
    """The table top's height (m, world z) from depth: the most populated 2 mm slice of heights within
    ``window_m`` of the world origin's (the robot stands on it) — the table is the largest horizontal
    surface every camera sees. 0.0 when the frames show no depth."""
    pts = fuse([backproject(f, f.depth_m > 0, stride=4, colour=False) for f in frames.values()]).points_world_m
    z = pts[np.abs(pts[:, 2]) < window_m, 2]
    if len(z) < 100:
        return 0.0
    counts, edges = np.histogram(z, bins=np.arange(-window_m, window_m + bin_m, bin_m))
    k = int(np.argmax(counts))
    in_peak = z[(z >= edges[max(k - 1, 0)]) & (z < edges[min(k + 2, len(edges) - 1)])]
    return round(float(np.median(in_peak)), 3)
