"""A pinch about a round part may turn about the part's axis.

When a tube (the snake's segment) rolls about its own axis, the material the pads first touched turns with it,
and contacts tracked faithfully (the deformation read-out, with colour) turn too. A grasp rebuilt from them
then tilts out of the source grasp's orientation by the roll, and a tilted pinch of a tube lying on a table
drives the lower finger towards the table or slips. For a round cross-section every turn of the pinch about the
tube's axis is as good a pinch, so the grasp is rebuilt from the contact pair turned about the tube's axis back
to where the source pinch sat relative to the source grasp's closing direction; the transferred contacts
themselves (what corr-eval scores) are left as they are.

The pads need not pinch a diameter: a pinch from above takes a chord above the axis (the snake's grasps in the
loop sit 5-7 mm above it). So the tube's axis is a circle fitted to the template's slice through the contacts,
not the contacts' midpoint, and the turn restores the pinch's offset from the axis as well as its direction.
Both are decided once per grasp, on the template fitted to the grasp's frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from dualmanip.types import FloatArray


@dataclass(frozen=True)
class RoundnessConfig:
    slice_m: float = 0.005  # half-thickness of the slice across the axis through the contacts' midpoint
    # std of the slice's radii about the fitted circle's centre over its radius: a square section's is 0.107
    # (tests/test_roll.py's box); the snake's fitted template at the loop's grasps 0.003-0.013 (radius 13.5 mm,
    # centre 13.3-13.8 mm above the table; single-change seeds 0-2)
    max_spread: float = 0.07
    # |contact's distance from the centre - radius| over the radius, for both contacts: the pads touch the tube
    # (the contacts are read off a noisy cloud)
    max_contact_error: float = 0.3
    min_arc_deg: float = 300.0  # the slice's points must cover this much of the circle (a whole tube, not a plate)
    axis_anchor_m: float = 0.01  # the axis is followed by two anchors this far either side of the centre


@dataclass(frozen=True)
class Tube:
    """A round part at a pinch: a point on its axis (in the contacts' slice), the axis and the radius."""

    centre_m: FloatArray  # (3,)
    axis: FloatArray  # (3,), unit
    radius_m: float


def _basis(axis: FloatArray, toward: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """Unit vectors (b1, b2) spanning the plane normal to ``axis`` (unit): b1 along ``toward`` projected into it,
    b2 = axis × b1. None when ``toward`` runs along the axis."""
    b1 = toward - (toward @ axis) * axis
    n = float(np.linalg.norm(b1))
    if n < 1e-6:
        return None
    b1 = b1 / n
    return b1, np.cross(axis, b1)


def fit_tube(points_m: FloatArray, contacts_m: FloatArray, axis: FloatArray, cfg: RoundnessConfig) -> Tube | None:
    """The round tube about ``axis`` (3,) that the surface ``points_m`` (N, 3) forms around the contacts (2, 3),
    or None when the slice of it through the contacts is not a whole circle with the contacts on it."""
    a = np.asarray(axis, float) / max(float(np.linalg.norm(axis)), 1e-12)
    mid = contacts_m.mean(axis=0)
    half = 0.5 * float(np.linalg.norm(contacts_m[1] - contacts_m[0]))
    if not np.isfinite(half) or half <= 0:
        return None
    basis = _basis(a, contacts_m[1] - contacts_m[0])
    if basis is None:  # the contacts lie along the axis: no pinch across it
        return None
    e1, e2 = basis
    rel = points_m - mid
    along = rel @ a
    uv = np.stack([rel @ e1, rel @ e2], axis=1)
    sel = (np.abs(along) < cfg.slice_m) & (np.linalg.norm(uv, axis=1) < 3.0 * half)
    if sel.sum() < 12:
        return None
    xy = uv[sel]
    # Algebraic circle fit: x^2 + y^2 = 2 cx x + 2 cy y + c
    M = np.column_stack([2.0 * xy, np.ones(len(xy))])
    sol, *_ = np.linalg.lstsq(M, (xy**2).sum(axis=1), rcond=None)
    c2 = sol[:2]
    r2 = sol[2] + c2 @ c2
    if not np.isfinite(r2) or r2 <= 0:
        return None
    radius = float(np.sqrt(r2))
    d = xy - c2
    radii = np.linalg.norm(d, axis=1)
    if radii.std() > cfg.max_spread * radius:
        return None
    centre = mid + c2[0] * e1 + c2[1] * e2
    for c in contacts_m:
        q = c - centre
        r_c = float(np.linalg.norm(q - (q @ a) * a))
        if abs(r_c - radius) > cfg.max_contact_error * radius:
            return None
    ang = np.sort(np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360.0)
    gaps = np.diff(np.concatenate([ang, ang[:1] + 360.0]))
    if 360.0 - gaps.max() < cfg.min_arc_deg:
        return None
    return Tube(centre, a, radius)


def pinch_about_axis(
    contacts_m: FloatArray, point_m: FloatArray, axis: FloatArray, closing: FloatArray
) -> FloatArray | None:
    """The contacts (2, 3) as (2, 2) coordinates about the axis line through ``point_m`` along ``axis``, in the
    plane normal to it, on the basis (``closing`` projected into that plane, axis × that). None when ``closing``
    runs along the axis (no basis)."""
    a = np.asarray(axis, float) / max(float(np.linalg.norm(axis)), 1e-12)
    basis = _basis(a, closing)
    if basis is None:
        return None
    rel = contacts_m - point_m
    return np.stack([rel @ basis[0], rel @ basis[1]], axis=1)


def roll_to_source(
    contacts_m: FloatArray,
    point_m: FloatArray,
    axis: FloatArray,
    closing_source: FloatArray,
    source_pinch: FloatArray,
) -> FloatArray:
    """The contact pair (2, 3) turned about the axis line (through ``point_m`` along ``axis``) by the angle that
    best brings it onto ``source_pinch`` (2, 2: :func:`pinch_about_axis` of the source pair in the source frame,
    on the basis of ``closing_source``): each contact keeps its distance from the axis and its place along it,
    and the pair comes back to where the source pinch sat about the tube relative to the closing direction.
    Unchanged when the closing direction runs along the axis."""
    a = np.asarray(axis, float) / max(float(np.linalg.norm(axis)), 1e-12)
    q = pinch_about_axis(contacts_m, point_m, a, closing_source)
    if q is None:
        return np.array(contacts_m, float)
    p = np.asarray(source_pinch, float)
    angle = np.arctan2(float(np.sum(q[:, 0] * p[:, 1] - q[:, 1] * p[:, 0])), float(np.sum(q * p)))
    return point_m + Rotation.from_rotvec(angle * a).apply(contacts_m - point_m)
