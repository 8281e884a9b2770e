"""Named points and directions a stage's constraints tie together: the active object's, in its own frame, and
the passive regions', in the world.

The active object's frame is the method's own estimate, never the simulator's body frame: the robust frame
(:func:`~dualmanip.semantic.grounding.region_frame`) of the object's observed cloud. When the object is in
the gripper, :func:`estimate_in_hand` turns one observation and the TCP pose (proprioception) into
``T_tcp_object``, the in-hand transform the pose solver needs; before a grasp, :func:`nominal_grasp` gives
the top-down grasp the interaction module would make at the grasp region, so a plan can be solved ahead.

Anchor names (what :mod:`~dualmanip.semantic.constraint_generation` and a VLM may use):

* ``active.centre`` / ``active.bottom`` (the lowest point, below the centre) / ``active.grasp`` (the TCP,
  between the pads) / ``active.region`` and ``active.region_tip`` (the stage's active region: its centre and
  its lowest point) — points, object frame;
* ``active.up`` (world up as the object is held now) / ``active.axis`` (its long axis) /
  ``active.region_axis`` (the active region's direction, signed from the object's centre towards the region)
  / ``active.closing_axis`` (the gripper's closing axis) — directions, object frame;
* ``passive{i}.point`` / ``.top`` / ``.base`` / ``.support`` (the region's point at its top, lowest and most
  populated heights) — points, world; ``passive{i}.normal`` / ``.axis`` / ``.direction`` — directions, world;
* with two passive objects ``between.mid`` (halfway, at the lower base) and ``between.line`` (from the first to
  the second, horizontal); and ``world.up``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from dualmanip.errors import InvalidInputError
from dualmanip.geometry import invert_T, make_T
from dualmanip.semantic.grounding import (
    UP,
    Grounding,
    GroundingError,
    RegionPoints,
    ground_points,
    region_frame,
    region_points,
    weighted_percentile,
)
from dualmanip.semantic.pointsets import principal_axes
from dualmanip.semantic.segmentation import Segmenter
from dualmanip.types import CameraFrame, FloatArray

Frames = Mapping[str, CameraFrame] | Sequence[CameraFrame]


@dataclass(frozen=True)
class Anchor:
    name: str
    kind: Literal["point", "direction"]
    frame: Literal["object", "world"]
    value: FloatArray
    description: str


@dataclass(frozen=True)
class ActiveObject:
    """The active object as observed: its estimated frame and the cloud in it.

    ``T_world_object``: the estimated object frame at observation time. ``T_tcp_object``: the in-hand
    transform (the object frame in the TCP frame) — measured when held, nominal before a grasp.
    """

    name: str
    T_world_object: FloatArray
    T_tcp_object: FloatArray
    points_object_m: FloatArray
    weights: FloatArray
    camera_count: int
    held: bool
    deformable: bool = False
    region: Grounding | None = None  # the stage's active region, grounded in the same observation


@dataclass(frozen=True)
class AnchorSet:
    """Anchors of one stage (see the module doc) plus the observations they came from."""

    anchors: Mapping[str, Anchor]
    active: ActiveObject
    passive: tuple[Grounding, ...] = field(default=())

    def __getitem__(self, name: str) -> FloatArray:
        return self.anchors[name].value

    def has(self, name: str) -> bool:
        return name in self.anchors

    def names(self, kind: str, frame: str) -> list[str]:
        return [a.name for a in self.anchors.values() if a.kind == kind and a.frame == frame]


def _frame_T(points: FloatArray, weights: FloatArray) -> FloatArray:
    f = region_frame(points, weights)
    return make_T(f.axes_world, f.centre_world_m)


@dataclass(frozen=True)
class InHandView:
    """One look at the held object: its points (world, at capture time) per prompt, and the TCP pose then.

    Build it with :func:`capture_view` as the frames arrive: the oracle segmenter's region masks need the
    simulator state the frames were rendered at."""

    T_world_tcp: FloatArray
    points: Mapping[str, RegionPoints]


def capture_view(frames: Frames, T_world_tcp: FloatArray, segmenter: Segmenter, prompts: Sequence[str]) -> InHandView:
    """Segment ``prompts`` in ``frames`` now (every masked point: see ``region_points(cluster=False)``)."""
    pts = {p: region_points(frames, segmenter, p, cluster=False) for p in prompts}
    return InHandView(np.asarray(T_world_tcp, float).copy(), pts)


def gather_in_hand(views: Sequence[InHandView], prompt: str, T_world_tcp_ref: FloatArray) -> RegionPoints:
    """``prompt``'s points over every view, each moved rigidly with the gripper to where it would be with the
    TCP at ``T_world_tcp_ref``: a held object moves with the TCP, so views from several poses fuse into one
    cloud that shows its sides, front and back."""
    pts, wts, raw, cams = [], [], [], 0
    for v in views:
        rp = v.points.get(prompt)
        if rp is None or len(rp) == 0:
            continue
        T = np.asarray(T_world_tcp_ref, float) @ invert_T(v.T_world_tcp)
        pts.append(rp.points_world_m @ T[:3, :3].T + T[:3, 3])
        wts.append(rp.weights)
        if rp.raw_mean_world_m is not None:
            raw.append(T[:3, :3] @ rp.raw_mean_world_m + T[:3, 3])
        cams += rp.camera_count
    if not pts:
        return RegionPoints(np.zeros((0, 3)), np.zeros(0), 0)
    return RegionPoints(np.concatenate(pts), np.concatenate(wts), cams, np.mean(raw, axis=0) if raw else None)


def _active_from_points(
    name: str,
    pts: RegionPoints,
    region_pts: RegionPoints | None,
    T_world_tcp: FloatArray,
    *,
    held: bool,
    region_prompt: str | None,
    region_description: str,
    deformable: bool,
) -> ActiveObject:
    if len(pts) < 15:
        raise GroundingError(f"the {name} is not in view ({len(pts)} points); cannot estimate its pose")
    T_world_object = _frame_T(pts.points_world_m, pts.weights)
    region = None
    if region_pts is not None and region_prompt is not None and len(region_pts) >= 15:
        obj, _, reg = (s.strip() for s in region_prompt.partition(":"))
        region = ground_points(region_pts, object_name=obj, region=reg or None, description=region_description or reg)
    T_obj_world = invert_T(T_world_object)
    return ActiveObject(
        name=name,
        T_world_object=T_world_object,
        T_tcp_object=invert_T(np.asarray(T_world_tcp, float)) @ T_world_object,
        points_object_m=pts.points_world_m @ T_obj_world[:3, :3].T + T_obj_world[:3, 3],
        weights=pts.weights,
        camera_count=pts.camera_count,
        held=held,
        deformable=deformable,
        region=region,
    )


def observe_active(
    frames: Frames,
    segmenter: Segmenter,
    name: str,
    T_world_tcp: FloatArray,
    *,
    held: bool,
    region_prompt: str | None = None,
    region_description: str = "",
    deformable: bool = False,
) -> ActiveObject:
    """The active object in one observation; ``T_world_tcp`` is the TCP now (held) or the planned grasp."""
    pts = region_points(frames, segmenter, name)
    rp = region_points(frames, segmenter, region_prompt) if region_prompt else None
    return _active_from_points(
        name,
        pts,
        rp,
        T_world_tcp,
        held=held,
        region_prompt=region_prompt,
        region_description=region_description,
        deformable=deformable,
    )


def estimate_in_hand(
    views: Sequence[InHandView],
    name: str,
    *,
    T_world_tcp_ref: FloatArray | None = None,
    region_prompt: str | None = None,
    region_description: str = "",
    deformable: bool = False,
) -> ActiveObject:
    """The held object from one or more views, expressed at the reference TCP pose (default: the first
    view's); ``T_tcp_object`` is the in-hand transform the pose solver needs."""
    if not views:
        raise GroundingError(f"no view of the {name} in the gripper")
    T_ref = np.asarray(views[0].T_world_tcp if T_world_tcp_ref is None else T_world_tcp_ref, float)
    pts = gather_in_hand(views, name, T_ref)
    rp = gather_in_hand(views, region_prompt, T_ref) if region_prompt else None
    return _active_from_points(
        name,
        pts,
        rp,
        T_ref,
        held=True,
        region_prompt=region_prompt,
        region_description=region_description,
        deformable=deformable,
    )


def nominal_grasp(grasp_region: Grounding) -> FloatArray:
    """``T_world_tcp`` of a top-down grasp at the grasp region's centre, closing across its minor side."""
    y = grasp_region.axes_world[:, 1].copy()
    y[2] = 0.0
    if np.linalg.norm(y) < 1e-6:
        y = np.array([0.0, 1.0, 0.0])
    y /= np.linalg.norm(y)
    z = -UP
    return make_T(np.stack([np.cross(y, z), y, z], axis=1), grasp_region.point_world_m)


def _point(name: str, frame: Literal["object", "world"], v: FloatArray | Sequence[float], what: str) -> Anchor:
    return Anchor(name, "point", frame, np.asarray(v, float), what)


def _dir(name: str, frame: Literal["object", "world"], v: FloatArray, what: str) -> Anchor:
    v = np.asarray(v, float)
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise InvalidInputError(f"anchor {name} has no direction")
    return Anchor(name, "direction", frame, v / n, what)


def _across(axis: FloatArray, up: FloatArray) -> FloatArray:
    """A mostly level axis made exactly level (its component along ``up`` removed), so that "upright" and
    "aligned with a level slot" never disagree over measurement noise; a steep axis is left as it is."""
    a = np.asarray(axis, float)
    if abs(a @ up) > 0.5:
        return a
    a = a - (a @ up) * up
    return a / np.linalg.norm(a)


TALL_RATIO = 3.0  # a held object's largest principal spread over its middle one (std) above which it is tall
TALL_WITHIN_DEG = 50.0  # ... and its long axis counts as its up when this close to the world's up


def shape_up(points_object_m: FloatArray, weights: FloatArray, up_now: FloatArray) -> FloatArray | None:
    """A tall object's own up (object frame): its long principal axis, signed towards ``up_now`` (the world's
    up as it is held now), when the points are tall (:data:`TALL_RATIO`) and that axis is within
    :data:`TALL_WITHIN_DEG` of ``up_now``; else None. A figurine the fingers turned as they closed hangs
    tilted: its up is its body's axis, not the world's up as it hangs."""
    if len(points_object_m) < 10:
        return None
    _, lam, vecs = principal_axes(points_object_m, weights)
    if lam[2] < TALL_RATIO**2 * lam[1]:
        return None
    axis = vecs[:, 2] * np.sign(vecs[:, 2] @ up_now)
    return axis if axis @ up_now >= np.cos(np.deg2rad(TALL_WITHIN_DEG)) else None


def build_anchors(active: ActiveObject, passive: Sequence[Grounding] = (), *, own_up: bool = False) -> AnchorSet:
    """Every anchor of a stage from the active object's observation and the grounded passive regions.
    ``own_up``: a tall held object's up is its long axis (:func:`shape_up`), not the world's up as it hangs."""
    a: dict[str, Anchor] = {}
    T_ow = invert_T(active.T_world_object)
    R_ow = T_ow[:3, :3]

    def to_obj(p_world: FloatArray) -> FloatArray:
        return R_ow @ p_world + T_ow[:3, 3]

    p, w = active.points_object_m, active.weights
    centre = np.zeros(3)
    up = R_ow @ UP
    tall = shape_up(p, w, up) if own_up and active.held and not active.deformable else None
    up = up if tall is None else tall
    height = p @ up  # along world up, in the object frame
    a["active.centre"] = _point("active.centre", "object", centre, "centre of the active object")
    low = float(weighted_percentile(height, w, 2.0))
    a["active.bottom"] = _point("active.bottom", "object", low * up, "lowest point of the object")
    a["active.grasp"] = _point("active.grasp", "object", invert_T(active.T_tcp_object)[:3, 3], "the TCP (pads)")
    a["active.up"] = _dir("active.up", "object", up, "world up as the object is held now")
    a["active.axis"] = _dir("active.axis", "object", _across(np.array([1.0, 0.0, 0.0]), up), "the object's long axis")
    R_ot = invert_T(active.T_tcp_object)[:3, :3]
    a["active.closing_axis"] = _dir("active.closing_axis", "object", R_ot[:, 1], "the gripper's closing axis")
    if active.region is not None:
        g = active.region
        rc = to_obj(g.point_world_m)
        tip = to_obj(np.array([*g.point_world_m[:2], g.base_z_m]))
        tip = rc + (tip - rc) @ up * up  # straight below the region's centre, at its lowest point
        a["active.region"] = _point("active.region", "object", rc, f"centre of {g.label}")
        a["active.region_tip"] = _point("active.region_tip", "object", tip, f"lowest point of {g.label}")
        axis = _across(R_ow @ g.axes_world[:, 0], up)
        if axis @ rc < 0:  # from the object's centre towards the region, along the region's axis
            axis = -axis
        a["active.region_axis"] = _dir("active.region_axis", "object", axis, f"axis of {g.label}")
    for i, g in enumerate(passive):
        k = f"passive{i}"
        c = g.point_world_m
        a[f"{k}.point"] = _point(f"{k}.point", "world", c, f"centre of {g.label}")
        a[f"{k}.top"] = _point(f"{k}.top", "world", [c[0], c[1], g.top_z_m], f"top of {g.label}")
        a[f"{k}.base"] = _point(f"{k}.base", "world", [c[0], c[1], g.base_z_m], f"lowest point of {g.label}")
        a[f"{k}.support"] = _point(f"{k}.support", "world", [c[0], c[1], g.support_z_m], f"main surface of {g.label}")
        a[f"{k}.normal"] = _dir(f"{k}.normal", "world", g.axes_world[:, 2], f"normal of {g.label}")
        a[f"{k}.axis"] = _dir(f"{k}.axis", "world", g.axes_world[:, 0], f"long axis of {g.label}")
        a[f"{k}.direction"] = _dir(f"{k}.direction", "world", g.direction_world, f"interaction direction of {g.label}")
    if len(passive) == 2:
        p0, p1 = passive[0].point_world_m, passive[1].point_world_m
        base = min(passive[0].base_z_m, passive[1].base_z_m)
        mid = np.array([*(p0[:2] + p1[:2]) / 2, base])
        a["between.mid"] = _point("between.mid", "world", mid, "halfway between the two passive objects")
        line = np.array([p1[0] - p0[0], p1[1] - p0[1], 0.0])
        a["between.line"] = _dir("between.line", "world", line, "from the first passive object to the second")
    a["world.up"] = _dir("world.up", "world", UP, "straight up")
    return AnchorSet(a, active, tuple(passive))
