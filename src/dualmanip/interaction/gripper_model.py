"""The Robotiq 2F-140 as boxes in its TCP frame, for collision checks against point clouds.

The boxes mirror :func:`dualmanip.robot.mjcf.gripper_xml` geom for geom (the tests compare them with
MuJoCo's own geoms), so a grasp that is collision-free here is collision-free for the simulated gripper.
TCP frame: origin at the pad centre, z = approach, y = closing axis; the flange is at z = -0.20 m.

Parts at opening ``o`` (pad inner faces at y = ±o/2):

* ``pad_left`` / ``pad_right``: 27 (x) x 8 (y) x 38 (z) mm, inner face at ±o/2, centred on z = 0.
* ``finger_left`` / ``finger_right``: the 12 mm finger links behind the pads, 35 mm wide, from the
  housing bottom (z = -0.105) to 1 mm past the pad tip (z = +0.020).
* ``housing``: flange to finger root (z ∈ [-0.200, -0.105]), 76 x 150 mm (it encloses the 76 mm coupling).

Every part is an axis-aligned box in the TCP frame, so a straight translation of the gripper along one
of its own axes (the approach along z, a finger closing along y) sweeps exactly the box spanning the
start and end positions: swept volumes are exact, not sampled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from dualmanip.errors import InvalidInputError, require_finite
from dualmanip.robot.spec import ROBOTIQ_2F140, GripperSpec
from dualmanip.types import FloatArray

PARTS = ("pad_left", "pad_right", "finger_left", "finger_right", "housing")
FINGER_PARTS = ("finger_left", "finger_right")
PAD_PARTS = ("pad_left", "pad_right")
# Figures that robot_mjcf hard-codes rather than reads from the spec.
_FINGER_LINK_EXTRA_HALF_WIDTH_M = 0.004  # finger link is 4 mm wider than the pad on each side
_COUPLING_RADIUS_M = 0.038


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in the TCP frame: ``lo_m`` and ``hi_m`` corners, metres."""

    lo_m: tuple[float, float, float]
    hi_m: tuple[float, float, float]

    @staticmethod
    def from_centre(centre_m: ArrayLike, half_m: ArrayLike) -> Box:
        c, h = np.asarray(centre_m, float), np.asarray(half_m, float)
        return Box(_t3(c - h), _t3(c + h))

    @property
    def lo(self) -> FloatArray:
        return np.asarray(self.lo_m)

    @property
    def hi(self) -> FloatArray:
        return np.asarray(self.hi_m)

    def shifted(self, offset_m: ArrayLike) -> Box:
        o = np.asarray(offset_m, float)
        return Box(_t3(self.lo + o), _t3(self.hi + o))

    def span(self, other: Box) -> Box:
        """Smallest box holding both: the exact volume swept by translating one onto the other along an axis."""
        return Box(_t3(np.minimum(self.lo, other.lo)), _t3(np.maximum(self.hi, other.hi)))

    def contains(self, local_m: FloatArray, margin_m: float = 0.0) -> np.ndarray:
        """(N,) bool: which TCP-frame points (N, 3) lie inside the box grown by ``margin_m``."""
        return np.all((local_m >= self.lo - margin_m) & (local_m <= self.hi + margin_m), axis=1)

    def corners(self) -> FloatArray:
        """(8, 3) corners in the TCP frame."""
        bits = (np.arange(8)[:, None] >> np.arange(3)) & 1
        return np.where(bits == 1, self.hi, self.lo)


def _t3(a: FloatArray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def as_points(name: str, points: FloatArray, *, allow_empty: bool = False) -> FloatArray:
    """``points`` as a finite (N, 3) float array, else :class:`InvalidInputError`."""
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidInputError(f"{name} must be an (N, 3) array of points, got shape {arr.shape}.")
    if arr.shape[0] == 0 and not allow_empty:
        raise InvalidInputError(f"{name} is empty; segment or crop the cloud again before checking grasps.")
    require_finite(name, arr)
    return arr


def gripper_boxes(opening_m: float, spec: GripperSpec = ROBOTIQ_2F140) -> dict[str, Box]:
    """The gripper's parts as boxes in the TCP frame at pad opening ``opening_m`` (clamped to the stroke)."""
    h = float(np.clip(opening_m, 0.0, spec.stroke_m)) / 2
    pad_hx, pad_hy, pad_hz = spec.pad_width_m / 2, spec.pad_thickness_m / 2, spec.pad_length_m / 2
    fin_hx = pad_hx + _FINGER_LINK_EXTRA_HALF_WIDTH_M
    fin_hy, fin_hz = spec.finger_thickness_m / 2, spec.finger_length_m / 2
    root_z = spec.housing_height_m - spec.tcp_offset_m  # finger root (housing bottom) in the TCP frame
    housing_hx, housing_hy = max(spec.housing_half_extent_m[0], _COUPLING_RADIUS_M), spec.housing_half_extent_m[1]
    boxes = {"housing": Box((-housing_hx, -housing_hy, -spec.tcp_offset_m), (housing_hx, housing_hy, root_z))}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        boxes[f"pad_{side}"] = Box.from_centre([0.0, sign * (h + pad_hy), 0.0], [pad_hx, pad_hy, pad_hz])
        y_fin = sign * (h + spec.pad_thickness_m + fin_hy)
        boxes[f"finger_{side}"] = Box.from_centre([0.0, y_fin, root_z + fin_hz], [fin_hx, fin_hy, fin_hz])
    return {p: boxes[p] for p in PARTS}


def to_tcp(T_world_tcp: FloatArray, points_world_m: FloatArray) -> FloatArray:
    """World points (N, 3) in the TCP frame."""
    return (points_world_m - T_world_tcp[:3, 3]) @ T_world_tcp[:3, :3]


def points_in_gripper(
    T_world_tcp: FloatArray,
    opening_m: float,
    points_world_m: FloatArray,
    *,
    margin_m: float = 0.0,
    spec: GripperSpec = ROBOTIQ_2F140,
) -> dict[str, np.ndarray]:
    """Which world points (N, 3) lie inside each gripper part at the TCP pose and opening.

    Returns ``{part: (N,) bool}`` for every name in :data:`PARTS`; ``margin_m`` grows every box."""
    pts = as_points("points", points_world_m, allow_empty=True)
    local = to_tcp(np.asarray(T_world_tcp, float), pts)
    return {name: box.contains(local, margin_m) for name, box in gripper_boxes(opening_m, spec).items()}


def between_pads(local_m: FloatArray, opening_m: float, spec: GripperSpec = ROBOTIQ_2F140) -> np.ndarray:
    """(N,) bool: TCP-frame points in the closing region — inside the pads' footprint (x within the pad
    width, z within the pad length) and strictly between the pad faces."""
    h = float(np.clip(opening_m, 0.0, spec.stroke_m)) / 2
    return (
        (np.abs(local_m[:, 0]) <= spec.pad_width_m / 2)
        & (np.abs(local_m[:, 2]) <= spec.pad_length_m / 2)
        & (np.abs(local_m[:, 1]) < h)
    )


def pad_contacts(
    T_world_tcp: FloatArray, opening_m: float, points_world_m: FloatArray, spec: GripperSpec = ROBOTIQ_2F140
) -> tuple[int, int] | None:
    """Indices of the points each pad touches first when closing from ``opening_m``: the outermost points
    between the pads along the closing axis, (-y side, +y side); None when the region is empty."""
    local = to_tcp(np.asarray(T_world_tcp, float), np.asarray(points_world_m, float))
    sel = np.flatnonzero(between_pads(local, opening_m, spec))
    if sel.size == 0:
        return None
    return int(sel[np.argmin(local[sel, 1])]), int(sel[np.argmax(local[sel, 1])])
