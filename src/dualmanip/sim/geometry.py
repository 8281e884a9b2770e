"""MJCF and camera authoring helpers (the rigid-body maths lives in :mod:`dualmanip.geometry`)."""

from __future__ import annotations

import numpy as np

from dualmanip.types import FloatArray


def look_at_rotation(eye: FloatArray, target: FloatArray, up: FloatArray | None = None) -> FloatArray:
    """Rotation whose columns are a MuJoCo camera's x (right), y (up) and z (backwards) axes.

    A MuJoCo camera looks along its -z axis with +y up in the image.
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking along `up`: pick any perpendicular
        right = np.cross(forward, np.array([1.0, 0.0, 0.0]))
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    return np.stack([right, cam_up, -forward], axis=1)


def xyaxes_attr(R: FloatArray) -> str:
    """MJCF ``xyaxes`` attribute for a rotation (its first two columns)."""
    return " ".join(f"{v:.6f}" for v in np.concatenate([R[:, 0], R[:, 1]]))
