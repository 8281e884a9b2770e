"""Method-side perception helpers: clouds from camera frames and the shared segmenter's masks.

Everything here uses what a robot has: depth frames, camera poses (calibration), masks from the
segmenter, and the robot's own geometry (to drop its own pixels, as any robot's self-filter does) and
the table plane it is bolted to.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import mujoco
import numpy as np

from dualmanip.pointcloud import backproject, fuse
from dualmanip.types import CameraFrame, FloatArray

ROBOT_BODY_PREFIXES = ("iiwa_", "gripper", "finger_")


def robot_geom_lut(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) bool: geoms of the robot itself (from the robot's own model, not the scene's state)."""
    lut = np.zeros(model.ngeom, bool)
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g])) or ""
        lut[g] = name.startswith(ROBOT_BODY_PREFIXES)
    return lut


@dataclass(frozen=True)
class ObjectView:
    """The active object's fused cloud with a per-point flag for the grounded region."""

    points_m: FloatArray  # (N, 3)
    in_region: np.ndarray  # (N,) bool
    time_s: float
    viewpoints_m: FloatArray  # (N, 3) the position of the camera that saw each point (the rig's calibration)
    colors_rgb: np.ndarray | None = None  # (N, 3) uint8 each point's pixel colour; None when a frame has no colour


def object_view(
    frames: Mapping[str, CameraFrame], segmenter: object, object_prompt: str, region_prompt: str | None
) -> ObjectView:
    clouds, flags, views = [], [], []
    t = 0.0
    for f in frames.values():
        m = segmenter.segment(f, object_prompt).mask  # type: ignore[attr-defined]
        r = segmenter.segment(f, region_prompt).mask if region_prompt else m  # type: ignore[attr-defined]
        valid = m & (f.depth_m > 0)
        c = backproject(f, valid)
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
    frames: Mapping[str, CameraFrame], robot_lut: np.ndarray, *, table_z_m: float = 0.0, stride: int = 2
) -> FloatArray:
    """Everything the cameras see except the robot itself and the table top it stands on."""
    clouds = []
    for f in frames.values():
        seg = f.segmentation
        not_robot = (seg < 0) | ~robot_lut[np.clip(seg, 0, None)]
        clouds.append(backproject(f, not_robot & (f.depth_m > 0), stride=stride))
    pts = fuse(clouds).points_world_m
    return pts[pts[:, 2] > table_z_m + 0.005]
