"""The oracle segmenter: the simulator's stand-in for SAM 3, the same for every method.

Object masks are the pixels whose geom belongs to one of the object's bodies. Region masks are the pixels
of the region's bodies, cut by the region's ``local_box`` where it has one: a pixel of the box's body is in
the region when its surface point, expressed in that body's frame, lies inside the box. **This reads
simulator state** (the body pose from ``data.xpos`` / ``data.xmat`` and, to find the exact surface point
behind each pixel, a ray cast into the scene) — acceptable only because this class *is* the oracle
segmenter, which stands in for a perception model that sees part boundaries directly. It returns nothing
but a mask: no pose, no coordinate ever leaves it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import mujoco
import numpy as np
from numpy.typing import NDArray

from dualmanip.errors import InvalidInputError, UnknownNameError
from dualmanip.scene import Catalogue, Region
from dualmanip.semantic.segmentation import Mask, resolve_prompt
from dualmanip.types import CameraFrame


class OracleSegmenter:
    """Masks from the simulator's segmentation image (geom ids): the named oracle stand-in for SAM 3.

    ``data`` must hold the state the frame was rendered at (the latest camera frame is at most one camera
    period old; for objects at rest that is the same state): a region cut by a box in a frame more than
    ``max_frame_age_s`` older than ``data`` raises :class:`InvalidInputError`. See the module doc.

    A method's frames carry no geom ids (``segmentation`` is None): ``id_image`` finds the simulator's id
    image of such a frame (:class:`~dualmanip.sim.cell.SimCell` keeps the recent ones); the simulator's own
    frames carry theirs.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        catalogue: Catalogue,
        *,
        max_frame_age_s: float = 0.3,
        id_image: Callable[[CameraFrame], NDArray[np.int32] | None] | None = None,
    ) -> None:
        self.model, self.data, self.catalogue = model, data, catalogue
        self.max_frame_age_s = max_frame_age_s
        self._id_image = id_image
        self._body_ids: dict[str, int] = {}

    @property
    def name(self) -> str:
        return "oracle"

    def _bid(self, body: str) -> int:
        if body not in self._body_ids:
            i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)
            if i < 0:
                raise UnknownNameError("body", body, [])
            self._body_ids[body] = int(i)
        return self._body_ids[body]

    def _ids(self, frame: CameraFrame) -> NDArray[np.int32]:
        seg = frame.segmentation
        if seg is None and self._id_image is not None:
            seg = self._id_image(frame)
        if seg is None:
            raise InvalidInputError(
                f"the oracle segmenter has no geom ids for the {frame.camera!r} frame at {frame.time_s:.3f} s; "
                "it segments only frames the simulator rendered recently"
            )
        return seg

    def _pixels_of(self, frame: CameraFrame, bodies: Sequence[str]) -> NDArray[np.bool_]:
        seg = self._ids(frame)
        ids = np.array([self._bid(b) for b in bodies])
        body_of_pixel = np.where(seg >= 0, self.model.geom_bodyid[np.clip(seg, 0, None)], -1)
        return np.isin(body_of_pixel, ids)

    def segment(self, frame: CameraFrame, prompt: str) -> Mask:
        entry, region = resolve_prompt(self.catalogue, prompt)
        label = f"{entry.name}: {region.name}" if region else entry.name
        if region is None:
            mask = self._pixels_of(frame, entry.bodies)
        else:
            mask = self._pixels_of(frame, region.bodies)
            if region.local_box is not None:
                age = float(self.data.time) - frame.time_s
                if abs(age) > self.max_frame_age_s:
                    raise InvalidInputError(
                        f"the {frame.camera!r} frame is {age:.2f} s older than the simulator state; the oracle "
                        "segmenter cuts regions with the current body pose, so segment frames as they arrive"
                    )
                mask &= ~self._pixels_of(frame, region.bodies[:1]) | self._box_pixels(frame, region)
        return Mask(frame.camera, mask, 1.0 if mask.any() else 0.0, label)

    def _box_pixels(self, frame: CameraFrame, region: Region) -> NDArray[np.bool_]:
        """Pixels of ``region.bodies[0]`` whose surface point lies in the region's body-local box.

        The surface point is found by casting the pixel's ray into the scene (exact, unaffected by depth
        noise or dropped depth); where the ray hits another geom than the image shows (a sliver at a
        silhouette), the measured depth is used instead.
        """
        assert region.local_box is not None
        body_px = self._pixels_of(frame, region.bodies[:1])
        out = np.zeros_like(body_px)
        rows, cols = np.nonzero(body_px)
        if rows.size == 0:
            return out
        K, T = frame.intrinsics, frame.T_world_cam
        rays_cam = np.stack([(cols - K.cx) / K.fx, (rows - K.cy) / K.fy, np.ones(rows.size)], axis=1)
        rays_world = rays_cam @ T[:3, :3].T
        n = rows.size
        geomid = np.full(n, -1, np.int32)
        dist = np.full(n, -1.0)
        origin = np.asarray(T[:3, 3], float)
        mujoco.mj_multiRay(
            self.model, self.data, origin, rays_world.reshape(-1), None, True, -1, geomid, dist, None, n, 10.0
        )
        hit_ok = (geomid == self._ids(frame)[rows, cols]) & (dist > 0)
        depth = frame.depth_m[rows, cols].astype(float)
        z = np.where(hit_ok, dist, depth)  # mj_multiRay's distance is along the ray, whose z component is 1
        valid = z > 0
        p_world = origin + rays_world * z[:, None]
        b = self._bid(region.bodies[0])
        R, t = self.data.xmat[b].reshape(3, 3), self.data.xpos[b]
        p_body = (p_world - t) @ R
        centre, half = (np.asarray(v, float) for v in region.local_box)
        inside = valid & np.all(np.abs(p_body - centre) <= half, axis=1)
        out[rows[inside], cols[inside]] = True
        return out
