"""Lifting an RGB-D frame's depth into world points, and fusing clouds of several cameras.

Conventions. ``T_world_cam`` uses the OpenCV camera frame (x right, y down, z forward). Pixel (u, v) =
(column, row) has its centre at integer coordinates. ``depth_m`` is z-depth along the optical axis (not the
distance along the pixel's ray), 0 where invalid. Nothing here depends on where the frame came from: the
simulator's cameras, a RealSense, or a recorded bag.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from dualmanip.errors import InvalidInputError, require_finite
from dualmanip.types import CameraFrame, CameraIntrinsics, FloatArray, PointCloud


@functools.lru_cache(maxsize=16)
def _ray_grid(intrinsics: CameraIntrinsics) -> FloatArray:
    """(H, W, 3) camera-frame rays ((u - cx) / fx, (v - cy) / fy, 1): multiply by z-depth to get points."""
    u = (np.arange(intrinsics.width_px) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height_px) - intrinsics.cy) / intrinsics.fy
    grid = np.empty((intrinsics.height_px, intrinsics.width_px, 3))
    grid[..., 0], grid[..., 1], grid[..., 2] = u[None, :], v[:, None], 1.0
    grid.flags.writeable = False  # shared by every caller through the cache
    return grid


def backproject(
    frame: CameraFrame, mask: NDArray[np.bool_] | None = None, *, stride: int = 1, colour: bool = True
) -> PointCloud:
    """World-frame points of the frame's valid depth pixels (depth > 0 and finite).

    ``mask``: optional (H, W) boolean selection. ``stride``: keep every ``stride``-th row and column.
    Colours (``colour=False``: none, and a deferred colour pass is not drawn) and (on the simulator's own
    frames) geom ids come from the same pixels.
    """
    require_finite("T_world_cam", frame.T_world_cam)
    if stride < 1:
        raise InvalidInputError(f"stride must be >= 1, got {stride}")
    depth = frame.depth_m
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise InvalidInputError(f"mask shape {mask.shape} does not match depth shape {depth.shape}")
        if mask.dtype != np.bool_:
            raise InvalidInputError(f"mask must be boolean, got dtype {mask.dtype}")
    sl = (slice(None, None, stride), slice(None, None, stride))
    z = depth[sl]
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0)
    if mask is not None:
        valid &= mask[sl]
    points_cam = _ray_grid(frame.intrinsics)[sl][valid] * z[valid, None].astype(np.float64)
    R, t = frame.T_world_cam[:3, :3], frame.T_world_cam[:3, 3]
    rgb = frame.rgb if colour else None
    colors = rgb[sl][valid] if rgb is not None else None
    ids = frame.segmentation[sl][valid] if frame.segmentation is not None else None
    return PointCloud(points_cam @ R.T + t, colors, ids)


def lift_pixels(frame: CameraFrame, px: NDArray[np.int_]) -> FloatArray:
    """World points (K, 3) of the integer pixels ``px`` (K, 2: column, row) inside the image, one per
    pixel however often it repeats; NaN where the depth is invalid."""
    px = np.asarray(px, int).reshape(-1, 2)
    z = frame.depth_m[px[:, 1], px[:, 0]].astype(np.float64)
    with np.errstate(invalid="ignore"):
        z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
    points_cam = _ray_grid(frame.intrinsics)[px[:, 1], px[:, 0]] * z[:, None]
    return np.asarray(points_cam @ frame.T_world_cam[:3, :3].T + frame.T_world_cam[:3, 3], float)


def fuse(clouds: Sequence[PointCloud]) -> PointCloud:
    """Concatenate clouds; colours / geom ids are kept only if every cloud has them."""
    if not clouds:
        return PointCloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int32))
    colors = [c.colors for c in clouds]
    ids = [c.geom_ids for c in clouds]
    return PointCloud(
        np.concatenate([c.points_world_m for c in clouds]),
        np.concatenate(colors) if all(c is not None for c in colors) else None,  # type: ignore[arg-type]
        np.concatenate(ids) if all(i is not None for i in ids) else None,  # type: ignore[arg-type]
    )
