"""A pinch about a round part may turn about the part's axis.

When a tube (the snake's segment) rolls about its own axis, the material the pads first touched turns with it,
and contacts tracked faithfully (the deformation read-out, with colour) turn too. A grasp rebuilt from them
then tilts out of the source grasp's orientation by the roll, and a tilted pinch of a tube lying on a table
drives the lower finger towards the table. For a round cross-section every diameter is the same pinch, so the
grasp is rebuilt from the contact pair turned back about the part's axis to the closing direction nearest the
source grasp's; the transferred contacts themselves (what corr-eval scores) are left as they are.

Whether the part is round is decided once per grasp, on the template fitted to the grasp's frame: its points in
a thin slice across the pads' axis must lie at one distance from the contacts' midpoint, all round.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualmanip.types import FloatArray


@dataclass(frozen=True)
class RoundnessConfig:
    slice_m: float = 0.005  # half-thickness of the slice across the axis through the contacts' midpoint
    # std of the slice's radii over their mean: a square section's is 0.105; the snake's fitted template at the grasp
    # 0.014-0.075 on the dev episodes (seeds 100-105)
    max_spread: float = 0.09
    # |mean radius - half the contacts' separation| over half the separation (the snake's: 0.03-0.21 on the dev
    # episodes: the contacts are read off a noisy cloud)
    max_radius_error: float = 0.3
    min_arc_deg: float = 300.0  # the slice's points must cover this much of the circle (a whole tube, not a plate)
    axis_anchor_m: float = 0.01  # the axis is followed by two anchors this far either side of the midpoint


def is_round(points_m: FloatArray, contacts_m: FloatArray, axis: FloatArray, cfg: RoundnessConfig) -> bool:
    """Whether the surface ``points_m`` (N, 3) around the contacts (2, 3) is a round tube about ``axis`` (3,)
    through their midpoint."""
    a = np.asarray(axis, float) / max(float(np.linalg.norm(axis)), 1e-12)
    mid = contacts_m.mean(axis=0)
    half = 0.5 * float(np.linalg.norm(contacts_m[1] - contacts_m[0]))
    rel = points_m - mid
    along = rel @ a
    radial = rel - along[:, None] * a
    r = np.linalg.norm(radial, axis=1)
    sel = (np.abs(along) < cfg.slice_m) & (r < 2.0 * max(half, 1e-6))
    if sel.sum() < 12 or half <= 0:
        return False
    rs = r[sel]
    if rs.std() > cfg.max_spread * rs.mean() or abs(rs.mean() - half) > cfg.max_radius_error * half:
        return False
    u = contacts_m[1] - contacts_m[0]
    u = u - (u @ a) * a
    u /= max(float(np.linalg.norm(u)), 1e-12)
    v = np.cross(a, u)
    ang = np.sort(np.degrees(np.arctan2(radial[sel] @ v, radial[sel] @ u)) % 360.0)
    gaps = np.diff(np.concatenate([ang, ang[:1] + 360.0]))
    return bool(360.0 - gaps.max() >= cfg.min_arc_deg)


def roll_to_source(contacts_m: FloatArray, axis: FloatArray, closing_source: FloatArray) -> FloatArray:
    """The contact pair (2, 3) turned about ``axis`` (3,) through its midpoint so that its direction is the one
    nearest ``closing_source`` (3,) that a turn about the axis can reach. Unchanged when the source closing
    direction is along the axis (no turn is defined)."""
    a = np.asarray(axis, float) / max(float(np.linalg.norm(axis)), 1e-12)
    mid = contacts_m.mean(axis=0)
    d = contacts_m[1] - contacts_m[0]
    d_perp = d - (d @ a) * a
    s_perp = closing_source - (closing_source @ a) * a
    n_d, n_s = float(np.linalg.norm(d_perp)), float(np.linalg.norm(s_perp))
    if n_d < 1e-9 or n_s < 1e-9:
        return np.array(contacts_m, float)
    if d_perp @ s_perp < 0:  # a pinch is the same with its jaws swapped: turn by less than a half turn
        s_perp = -s_perp
    e1, e2 = d_perp / n_d, s_perp / n_s
    angle = np.arctan2(np.cross(e1, e2) @ a, e1 @ e2)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)
    return mid + (contacts_m - mid) @ R.T
