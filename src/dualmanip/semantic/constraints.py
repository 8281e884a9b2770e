"""The relation set (CoPa-style) as data: each relation a frozen dataclass whose cost is zero exactly when it holds.

A relation ties a feature of the **active object** — a point or a direction in the object's own frame, as
estimated from the observation (:mod:`dualmanip.semantic.anchors`) — to the scene in the **world** frame.
Its cost ``E(T) = |r(T)|^2`` is a function of ``T = T_world_object``, the pose the object should take (the
end-effector pose follows through the fixed in-hand transform: ``T_world_tcp = T @ inv(T_tcp_object)``);
``r`` is a residual vector in metres, with angles measured as the chord they sweep at ``ANGLE_SCALE_M``
(5 cm per radian, so 1 degree weighs about as much as 1 mm). The solver minimises ``sum(weight * E)``.

==================  ======================================================  ===========================
relation            holds when                                              residual
==================  ======================================================  ===========================
point_point         ``|T p - q| == distance_m``                             ``(|Tp - q| - d) * unit``
point_plane         ``lo <= n . (T p - c) <= hi``                           hinge of the signed distance
parallel            ``R a`` along ``b`` (``fold`` 1: same sense; 2: either   chord / ``sin 2θ`` vector
                    sense; 4: or at right angles, a square's symmetry)
perpendicular       ``R a . b == 0``                                        the dot product
collinear           line (``T p``, ``R a``) is the line (``c``, ``d``)      offset from the line + chord
above               ``T p`` within ``radius_m`` of the vertical through     horizontal excess, height
                    ``q`` and ``min_height_m <= z - q_z <= max_height_m``   hinge
inside              ``T p`` inside a vertical cylinder or a box             distance outside the shape
==================  ======================================================  ===========================

Every relation also has ``weight`` (the paper's lambda), a human ``label`` naming the anchors it ties,
and ``tolerance`` (what counts as satisfied, in the residual's metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np

from dualmanip.errors import InvalidInputError
from dualmanip.types import FloatArray

ANGLE_SCALE_M = 0.05  # metres of residual per radian of misalignment
DEFAULT_TOLERANCE_M = 1e-3


def _vec(name: str, v: object, *, unit: bool = False) -> FloatArray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{name} must be 3 finite numbers, got {v!r}")
    if unit:
        n = float(np.linalg.norm(a))
        if n < 1e-9:
            raise InvalidInputError(f"{name} must be a non-zero direction")
        a = a / n
    a.flags.writeable = False
    return a


def _hinge(x: float, lo: float, hi: float) -> float:
    return lo - x if x < lo else (x - hi if x > hi else 0.0)


class Relation:
    """Base of every relation: ``residual(T) -> (k,)`` in metres; ``cost = |residual|^2``."""

    kind: ClassVar[str]
    weight: float
    label: str
    tolerance: float

    def residual(self, T_world_object: FloatArray) -> FloatArray:
        raise NotImplementedError

    def cost(self, T_world_object: FloatArray) -> float:
        """The violation energy E(T) (m^2): 0 exactly when the relation holds."""
        r = self.residual(T_world_object)
        return float(r @ r)

    def violation(self, T_world_object: FloatArray) -> float:
        """``sqrt(cost)``: how far from holding, in metres (angles as chords at ``ANGLE_SCALE_M``)."""
        return float(np.sqrt(self.cost(T_world_object)))

    def holds(self, T_world_object: FloatArray) -> bool:
        return self.violation(T_world_object) <= self.tolerance

    def _check_weight(self) -> None:
        if not (np.isfinite(self.weight) and self.weight > 0):
            raise InvalidInputError(f"{self.kind}: weight must be > 0, got {self.weight}")


def _apply(T: FloatArray, p: FloatArray) -> FloatArray:
    return T[:3, :3] @ p + T[:3, 3]


@dataclass(frozen=True)
class PointPoint(Relation):
    """Active point ``point_object`` at ``distance_m`` from world point ``target_world``."""

    point_object: FloatArray
    target_world: FloatArray
    distance_m: float = 0.0
    weight: float = 1.0
    label: str = "point_point"
    tolerance: float = DEFAULT_TOLERANCE_M
    kind: ClassVar[str] = "point_point"

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_object", _vec("point_object", self.point_object))
        object.__setattr__(self, "target_world", _vec("target_world", self.target_world))
        if not (np.isfinite(self.distance_m) and self.distance_m >= 0):
            raise InvalidInputError(f"point_point: distance_m must be >= 0, got {self.distance_m}")
        self._check_weight()

    def residual(self, T_world_object: FloatArray) -> FloatArray:
        d = _apply(T_world_object, self.point_object) - self.target_world
        if self.distance_m == 0.0:
            return d
        n = float(np.linalg.norm(d))
        return np.array([n - self.distance_m])


@dataclass(frozen=True)
class PointPlane(Relation):
    """Signed distance of the active point from the plane (``plane_point_world``, ``normal_world``) in [lo, hi]."""

    point_object: FloatArray
    plane_point_world: FloatArray
    normal_world: FloatArray
    min_m: float = 0.0
    max_m: float = 0.0
    weight: float = 1.0
    label: str = "point_plane"
    tolerance: float = DEFAULT_TOLERANCE_M
    kind: ClassVar[str] = "point_plane"

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_object", _vec("point_object", self.point_object))
        object.__setattr__(self, "plane_point_world", _vec("plane_point_world", self.plane_point_world))
        object.__setattr__(self, "normal_world", _vec("normal_world", self.normal_world, unit=True))
        if not (np.isfinite(self.min_m) and np.isfinite(self.max_m) and self.min_m <= self.max_m):
            raise InvalidInputError(f"point_plane: need finite min_m <= max_m, got {self.min_m}, {self.max_m}")
        self._check_weight()

    def residual(self, T_world_object: FloatArray) -> FloatArray:
        s = float(self.normal_world @ (_apply(T_world_object, self.point_object) - self.plane_point_world))
        return np.array([_hinge(s, self.min_m, self.max_m)])


@dataclass(frozen=True)
class Parallel(Relation):
    """Active direction ``axis_object`` along world direction ``axis_world``, up to ``fold``-fold symmetry."""

    axis_object: FloatArray
    axis_world: FloatArray
    fold: Literal[1, 2, 4] = 2
    weight: float = 1.0
    label: str = "parallel"
    tolerance: float = DEFAULT_TOLERANCE_M
    kind: ClassVar[str] = "parallel"

    def __post_init__(self) -> None:
        object.__setattr__(self, "axis_object", _vec("axis_object", self.axis_object, unit=True))
        object.__setattr__(self, "axis_world", _vec("axis_world", self.axis_world, unit=True))
        if self.fold not in (1, 2, 4):
            raise InvalidInputError(f"parallel: fold must be 1, 2 or 4, got {self.fold}")
        self._check_weight()

    def residual(self, T_world_object: FloatArray) -> FloatArray:
        a = T_world_object[:3, :3] @ self.axis_object
        b = self.axis_world
        if self.fold == 1:
            return ANGLE_SCALE_M * (a - b)  # |a - b| = 2 sin(θ/2): zero only at θ = 0
        s = np.cross(a, b)  # |s| = sin θ: zero at 0 and 180 degrees
        if self.fold == 2:
            return ANGLE_SCALE_M * s
        return ANGLE_SCALE_M * 2.0 * float(a @ b) * s  # |.| = sin 2θ: zero at 0, 90, 180 degrees


@dataclass(frozen=True)
class Perpendicular(Relation):
    """Active direction ``axis_object`` at right angles to world direction ``axis_world``."""

    axis_object: FloatArray
    axis_world: FloatArray
    weight: float = 1.0
    label: str = "perpendicular"
    tolerance: float = DEFAULT_TOLERANCE_M
    kind: ClassVar[str] = "perpendicular"

    def __post_init__(self) -> None:
        object.__setattr__(self, "axis_object", _vec("axis_object", self.axis_object, unit=True))
        object.__setattr__(self, "axis_world", _vec("axis_world", self.axis_world, unit=True))
        self._check_weight()

    def residual(self, T_world_object: FloatArray) -> FloatArray:
        return np.array([ANGLE_SCALE_M * float((T_world_object[:3, :3] @ self.axis_object) @ self.axis_world)])


@dataclass(frozen=True)
class Collinear(Relation):
    """The active line (point ``point_object``, direction ``axis_object``) lies on the world line (``line_point_world``,
    ``line_axis_world``): the point is on the line and the directions are parallel (either sense)."""

    point_object: FloatArray
    axis_object: FloatArray
    line_point_world: FloatArray
    line_axis_world: FloatArray
    weight: float = 1.0
    label: str = "collinear"
    tolerance: float = DEFAULT_TOLERANCE_M
    kind: ClassVar[str] = "collinear"

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_object", _vec("point_object", self.point_object))
        object.__setattr__(self, "axis_object", _vec("axis_object", self.axis_object, unit=True))
        object.__setattr__(self, "line_point_world", _vec("line_point_world", self.line_point_world))
        object.__setattr__(self, "line_axis_world", _vec("line_axis_world", self.line_axis_world, unit=True))
        self._check_weight()

    def residual(self, T_world_object: FloatArray) -> FloatArray:
        d = self.line_axis_world
        off = _apply(T_world_object, self.point_object) - self.line_point_world
        perp = off - (off @ d) * d
        a = T_world_object[:3, :3] @ self.axis_object
        return np.concatenate([perp, ANGLE_SCALE_M * np.cross(a, d)])


@dataclass(frozen=True)
class Above(Relation):
    """Active point within ``radius_m`` of the vertical through ``target_world``, between ``min_height_m`` and
    ``max_height_m`` above it (world z)."""

    point_object: FloatArray
    target_world: FloatArray
    min_height_m: float = 0.0
    max_height_m: float = np.inf
    radius_m: float = 0.0
    weight: float = 1.0
    label: str = "above"
    tolerance: float = DEFAULT_TOLERANCE_M
    kind: ClassVar[str] = "above"

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_object", _vec("point_object", self.point_object))
        object.__setattr__(self, "target_world", _vec("target_world", self.target_world))
        if not (np.isfinite(self.min_height_m) and self.min_height_m <= self.max_height_m and self.radius_m >= 0):
            raise InvalidInputError(
                f"above: need finite min_height_m <= max_height_m and radius_m >= 0, got "
                f"{self.min_height_m}, {self.max_height_m}, {self.radius_m}"
            )
        self._check_weight()

    def residual(self, T_world_object: FloatArray) -> FloatArray:
        d = _apply(T_world_object, self.point_object) - self.target_world
        r = float(np.hypot(d[0], d[1]))
        horiz = d[:2] * (max(r - self.radius_m, 0.0) / r) if r > 0 else np.zeros(2)
        return np.array([horiz[0], horiz[1], _hinge(float(d[2]), self.min_height_m, self.max_height_m)])


@dataclass(frozen=True)
class Inside(Relation):
    """Active point inside a vertical cylinder (``radius_m`` about ``centre_world``, z within ``half_height_m`` of
    the centre's) or a box (``half_extents_m`` about ``centre_world`` along the columns of ``axes_world``)."""

    point_object: FloatArray
    centre_world: FloatArray
    shape: Literal["cylinder", "box"] = "cylinder"
    radius_m: float = 0.0
    half_height_m: float = 0.0
    half_extents_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axes_world: FloatArray = field(default_factory=lambda: np.eye(3))
    weight: float = 1.0
    label: str = "inside"
    tolerance: float = DEFAULT_TOLERANCE_M
    kind: ClassVar[str] = "inside"

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_object", _vec("point_object", self.point_object))
        object.__setattr__(self, "centre_world", _vec("centre_world", self.centre_world))
        axes = np.asarray(self.axes_world, float)
        if axes.shape != (3, 3) or not np.allclose(axes.T @ axes, np.eye(3), atol=1e-6):
            raise InvalidInputError("inside: axes_world must be a 3x3 rotation (columns = box axes)")
        object.__setattr__(self, "axes_world", axes)
        if self.shape not in ("cylinder", "box"):
            raise InvalidInputError(f"inside: shape must be 'cylinder' or 'box', got {self.shape!r}")
        sizes = (self.radius_m, self.half_height_m, *self.half_extents_m)
        if not all(np.isfinite(s) and s >= 0 for s in sizes):
            raise InvalidInputError(f"inside: sizes must be finite and >= 0, got {sizes}")
        self._check_weight()

    def residual(self, T_world_object: FloatArray) -> FloatArray:
        d = _apply(T_world_object, self.point_object) - self.centre_world
        if self.shape == "cylinder":
            r = float(np.hypot(d[0], d[1]))
            horiz = d[:2] * (max(r - self.radius_m, 0.0) / r) if r > 0 else np.zeros(2)
            return np.array([horiz[0], horiz[1], _hinge(float(d[2]), -self.half_height_m, self.half_height_m)])
        local = self.axes_world.T @ d
        half = np.asarray(self.half_extents_m, float)
        return np.sign(local) * np.maximum(np.abs(local) - half, 0.0)


RELATIONS: dict[str, type[Relation]] = {
    cls.kind: cls for cls in (PointPoint, PointPlane, Parallel, Perpendicular, Collinear, Above, Inside)
}


@dataclass(frozen=True)
class ConstraintSet:
    """The stage-specific constraint set C_i = {C_ik}: relations and who chose them (``embedded`` / ``vlm:…``)."""

    relations: tuple[Relation, ...]
    source: str
    stage: str = ""

    def total_cost(self, T_world_object: FloatArray) -> float:
        """``sum(weight * E(T))`` (m^2)."""
        return float(sum(r.weight * r.cost(T_world_object) for r in self.relations))

    def violations(self, T_world_object: FloatArray) -> dict[str, float]:
        """Per relation ``label`` → violation in metres (labels made unique with ``#k``)."""
        out: dict[str, float] = {}
        for r in self.relations:
            key = r.label if r.label not in out else f"{r.label}#{len(out)}"
            out[key] = r.violation(T_world_object)
        return out

    def satisfied(self, T_world_object: FloatArray) -> bool:
        return all(r.holds(T_world_object) for r in self.relations)

    def describe(self) -> list[str]:
        return [f"{r.label} (λ={r.weight:g})" for r in self.relations]
