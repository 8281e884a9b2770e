"""Small tracked tilts are sensor noise: the one levelling rule DualManip and the geometric baselines share."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dualmanip.types import FloatArray

__all__ = ["level_small_tilt"]


def level_small_tilt(T_now_ref: FloatArray, centre_ref_m: FloatArray, max_tilt_rad: float) -> FloatArray:
    """``T_now_ref`` (4, 4) with its tilt (the rotation left after the turn about world z) removed when
    below ``max_tilt_rad``, pivoting about the tracked object centre ``centre_ref_m`` (3,) so the centre
    stays where it was tracked. Depth noise on a few-centimetre object makes a tracked roll/pitch jitter
    by a few degrees, and a tilted grasp then fails the table check; a larger tilt is followed."""
    q = Rotation.from_matrix(T_now_ref[:3, :3]).as_quat()  # x, y, z, w
    twist_q = np.array([0.0, 0.0, q[2], q[3]])
    if np.linalg.norm(twist_q) < 1e-9:
        return T_now_ref
    twist = Rotation.from_quat(twist_q / np.linalg.norm(twist_q))
    tilt = (Rotation.from_matrix(T_now_ref[:3, :3]) * twist.inv()).magnitude()
    if tilt >= max_tilt_rad:
        return T_now_ref
    centre_now = T_now_ref[:3, :3] @ centre_ref_m + T_now_ref[:3, 3]
    T = np.eye(4)
    T[:3, :3] = twist.as_matrix()
    T[:3, 3] = centre_now - T[:3, :3] @ centre_ref_m
    return T
