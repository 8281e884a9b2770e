"""Draw a stage's anchors (grounded points and directions) on a camera image: what the VLM is shown when it
chooses constraints, and what ``dualmanip plan`` saves.

Active anchors (object frame) are drawn where the object is observed (``anchors.active.T_world_object``);
with a solve result, the active points are drawn again (green) where the solved pose puts them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dualmanip.semantic.anchors import AnchorSet
from dualmanip.types import CameraFrame, FloatArray

ARROW_M = 0.06
COLOURS = {"active": (255, 140, 0), "passive": (0, 200, 255), "other": (255, 230, 0), "solved": (40, 220, 60)}


def project(frame: CameraFrame, points_world_m: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Pixel coordinates (N, 2) (u = column, v = row) of world points, and which lie in front of the camera."""
    p = np.atleast_2d(np.asarray(points_world_m, float))
    T = frame.T_world_cam
    cam = (p - T[:3, 3]) @ T[:3, :3]
    K = frame.intrinsics
    z = cam[:, 2]
    front = z > 1e-3
    zs = np.where(front, z, 1.0)
    uv = np.stack([K.fx * cam[:, 0] / zs + K.cx, K.fy * cam[:, 1] / zs + K.cy], axis=1)
    return uv, front


def _group(name: str) -> str:
    head = name.split(".")[0]
    return "active" if head == "active" else ("passive" if head.startswith("passive") else "other")


def annotate(
    frame: CameraFrame, anchors: AnchorSet, *, T_world_object_solved: FloatArray | None = None, scale: int = 3
) -> NDArray[np.uint8]:
    """An (H*scale, W*scale, 3) uint8 copy of the frame's RGB with the anchors drawn and labelled."""
    from PIL import Image, ImageDraw

    base = frame.rgb if frame.rgb is not None else np.zeros((*frame.depth_m.shape, 3), np.uint8)
    img = Image.fromarray(np.asarray(base, np.uint8)).resize((base.shape[1] * scale, base.shape[0] * scale))
    draw = ImageDraw.Draw(img)
    T_obj = anchors.active.T_world_object

    def world(v: FloatArray, kind: str, frame_name: str, T: FloatArray) -> FloatArray:
        if frame_name == "world":
            return v
        return T[:3, :3] @ v + (T[:3, 3] if kind == "point" else 0.0)

    points: dict[str, FloatArray] = {}
    for a in anchors.anchors.values():
        if a.kind == "point":
            points[a.name] = world(a.value, "point", a.frame, T_obj)
    labelled: list[tuple[float, float]] = []
    for a in anchors.anchors.values():
        colour = COLOURS[_group(a.name)]
        if a.kind == "point":
            uv, front = project(frame, points[a.name])
            (u, v) = uv[0]
            if not front[0]:
                continue
            u, v = u * scale, v * scale
            draw.ellipse([u - 4, v - 4, u + 4, v + 4], outline=colour, width=2)
            dy = 10 * sum(1 for (pu, pv) in labelled if abs(pu - u) < 40 and abs(pv - v) < 10)
            draw.text((u + 6, v - 6 + dy), a.name, fill=colour)
            labelled.append((u, v))
        else:
            root = _root_of(a.name, points)
            if root is None:
                continue
            tip = root + ARROW_M * world(a.value, "direction", a.frame, T_obj)
            uv, front = project(frame, np.stack([root, tip]))
            if not front.all():
                continue
            (u0, v0), (u1, v1) = uv * scale
            draw.line([u0, v0, u1, v1], fill=colour, width=2)
            draw.text((u1 + 3, v1 - 6), a.name.split(".")[-1], fill=colour)
    if T_world_object_solved is not None:
        for a in anchors.anchors.values():
            if a.kind == "point" and a.frame == "object":
                uv, front = project(frame, world(a.value, "point", "object", T_world_object_solved))
                (u, v) = uv[0]
                if front[0]:
                    u, v = u * scale, v * scale
                    draw.rectangle([u - 3, v - 3, u + 3, v + 3], outline=COLOURS["solved"], width=2)
    return np.asarray(img, np.uint8)


def _root_of(direction: str, points: dict[str, FloatArray]) -> FloatArray | None:
    """Where to draw a direction from: its owner's centre point."""
    head = direction.rsplit(".", 1)[0]
    for cand in (f"{head}.point", f"{head}.centre", f"{head}.mid"):
        if cand in points:
            return points[cand]
    if direction == "active.region_axis" and "active.region" in points:
        return points["active.region"]
    return points.get("active.centre") if head == "active" else None
