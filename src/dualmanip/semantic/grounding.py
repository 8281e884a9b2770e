"""Interaction grounding: a region's masks → its 3-D interaction point p and direction v (the paper's p_i, v_i).

Pipeline for one region (or whole object): the segmenter's mask in every camera → world points
(:func:`~dualmanip.semantic.pointsets.region_points`: per camera the largest cluster, weighted by the depth
error) → a robust frame (:func:`~dualmanip.semantic.pointsets.region_frame`: normal, major and minor axes,
trimmed extents) → the grounding:

* the **robust centroid** ``point_world_m``: the centre of the trimmed (2–98 %, weighted) extent in that
  frame, which unlike the mean is not dragged towards whichever side the cameras happen to see; for an
  elongated region (a slot) its across-the-axis coordinate is the median of its centre line instead;
* for an **opening** (a description naming an opening, open top, rim or mouth) the point is instead the
  centre of a circle fitted to the rim band (the top 1.5 cm of the region), at rim height: the visible
  walls of a container are one-sided, its rim is seen nearly all round;
* heights in world z: ``top_z_m`` (98 %), ``base_z_m`` (2 %) and ``support_z_m`` (the most populated
  horizontal level: a container's floor, a seat's surface, a slot's rail tops);
* the direction v from an :class:`~dualmanip.semantic.orientation.OrientationEstimator` (default the
  embedded :class:`~dualmanip.semantic.orientation.GeometricOrientation`); an axis is signed towards the end
  where more of the region lies, counting parts the cluster step dropped (a PCIe slot's bracket end).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dualmanip.semantic.orientation import (
    GeometricOrientation,
    OrientationEstimator,
    SofarOrientation,
    get_orientation,
    wants_axis,
)
from dualmanip.semantic.pointsets import (
    MIN_POINTS,
    TRIM,
    UP,
    GroundingError,
    RegionFrame,
    RegionPoints,
    largest_cluster,
    region_frame,
    region_points,
    weighted_percentile,
)
from dualmanip.semantic.segmentation import Segmenter, resolve_prompt
from dualmanip.types import CameraFrame, FloatArray

OPENING_CUES = frozenset(["opening", "open", "rim", "mouth"])
RIM_BAND_M = 0.015
SKEW_MIN_M = 0.002


@dataclass(frozen=True)
class Grounding:
    """A grounded interaction region in the world frame at observation time (see the module doc)."""

    object: str
    region: str | None
    description: str
    point_world_m: FloatArray
    direction_world: FloatArray
    n_points: int
    camera_count: int
    axes_world: FloatArray
    half_extent_m: FloatArray
    top_z_m: float
    base_z_m: float
    support_z_m: float
    skew_m: float = 0.0  # how much more of the region lies towards +axes[:, 0] than its centre suggests

    @property
    def label(self) -> str:
        return f"{self.object}: {self.region}" if self.region else self.object


# -- point sets -------------------------------------------------------------------------------------------


def _words(text: str) -> set[str]:
    return {w.strip(".,;:()'\"").lower() for w in text.split()}


def is_opening(description: str) -> bool:
    """Whether a region description names a container's opening (its interaction point is the rim's centre)."""
    return bool(_words(description) & OPENING_CUES)


def fit_circle(xy: FloatArray, w: FloatArray | None = None, *, iterations: int = 3) -> tuple[FloatArray, float]:
    """Centre (2,) and radius of the circle through (N, 2) points: weighted algebraic (Kasa) fit, refit
    twice without the points more than three median deviations off it."""
    w = np.ones(len(xy)) if w is None else np.asarray(w, float)
    keep = np.ones(len(xy), bool)
    c, r = xy.mean(axis=0), 0.0
    for _ in range(iterations):
        x, y, ww = xy[keep, 0], xy[keep, 1], np.sqrt(w[keep])
        A = np.stack([x, y, np.ones_like(x)], axis=1) * ww[:, None]
        b = (x**2 + y**2) * ww
        sol, *_ = np.linalg.lstsq(A, b, rcond=None)
        c = sol[:2] / 2
        r = float(np.sqrt(max(sol[2] + c @ c, 0.0)))
        res = np.abs(np.linalg.norm(xy - c, axis=1) - r)
        mad = float(np.median(res[keep])) + 1e-4
        keep = res < 3.0 * mad
        if keep.sum() < 8:
            break
    return c, r


def ground_points(
    region_pts: RegionPoints,
    *,
    object_name: str,
    region: str | None,
    description: str,
    orientation: OrientationEstimator | None = None,
) -> Grounding:
    """A :class:`Grounding` from already gathered region points."""
    if len(region_pts) < MIN_POINTS:
        where = f"{object_name}: {region}" if region else object_name
        raise GroundingError(
            f"{where!r} is not in view ({len(region_pts)} points over {region_pts.camera_count} camera(s), need "
            f"{MIN_POINTS}); move the camera or the object into view"
        )
    p, w = region_pts.points_world_m, region_pts.weights
    frame = region_frame(p, w)
    est = orientation or GeometricOrientation()
    if isinstance(est, GeometricOrientation):
        v = est.orient(p, description, weights=w)
    else:
        v = np.asarray(est.orient(p, description), float)
    norm = float(np.linalg.norm(v))
    if not np.isfinite(norm) or norm < 1e-9:
        raise GroundingError(f"orientation estimator {est.name!r} returned no direction for {description!r}")
    skew = frame.skew_m
    if region_pts.raw_mean_world_m is not None:  # parts the cluster step dropped still say which end is which
        skew = float((region_pts.raw_mean_world_m - frame.centre_world_m) @ frame.axes_world[:, 0])
    if wants_axis(description) and abs(skew) > SKEW_MIN_M and (v @ frame.axes_world[:, 0]) * skew < 0:
        v = -v
    z = p[:, 2]
    top, base = weighted_percentile(z, w, TRIM[::-1])
    point = frame.centre_world_m
    if wants_axis(description):
        point = _centre_line(p, frame)
    if is_opening(description) or (region is not None and is_opening(region)):
        rim = z >= top - RIM_BAND_M
        if rim.sum() >= MIN_POINTS:
            c, _ = fit_circle(p[rim, :2], w[rim])
            point = np.array([c[0], c[1], top])
    return Grounding(
        object=object_name,
        region=region,
        description=description,
        point_world_m=point,
        direction_world=v / norm,
        n_points=len(region_pts),
        camera_count=region_pts.camera_count,
        axes_world=frame.axes_world,
        half_extent_m=frame.half_extent_m,
        top_z_m=float(top),
        base_z_m=float(base),
        support_z_m=support_level(z, w),
        skew_m=skew,
    )


def _centre_line(p: FloatArray, frame: RegionFrame, bin_m: float = 0.004) -> FloatArray:
    """The centre of an elongated region, its across-the-axis coordinate taken as the median over short
    stretches along the axis of the midpoint between the stretch's two edges: where the edges run slantwise
    across the pixel grid, their one-pixel quantisation averages out along the length."""
    u, v = frame.axes_world[:, 0], frame.axes_world[:, 1]
    d = p - frame.centre_world_m
    a, b = d @ u, d @ v
    mids = []
    for k in np.unique(np.floor(a / bin_m)):
        sel = np.floor(a / bin_m) == k
        if sel.sum() >= 3:
            mids.append(0.5 * (b[sel].min() + b[sel].max()))
    if len(mids) < 5:
        return frame.centre_world_m
    return frame.centre_world_m + float(np.median(mids)) * v


def support_level(z: FloatArray, w: FloatArray, bin_m: float = 0.002) -> float:
    """The most populated horizontal level (m): the weighted mode of heights, refined to a local median."""
    edges = np.arange(z.min() - bin_m, z.max() + 2 * bin_m, bin_m)
    hist, _ = np.histogram(z, bins=edges, weights=w)
    smooth = np.convolve(hist, [0.25, 0.5, 0.25], mode="same")
    peak = edges[int(np.argmax(smooth))] + bin_m / 2
    near = np.abs(z - peak) <= 1.5 * bin_m
    return float(weighted_percentile(z[near], w[near], 50.0)) if near.any() else float(peak)


def ground(
    frames: Mapping[str, CameraFrame] | Sequence[CameraFrame],
    segmenter: Segmenter,
    prompt: str,
    *,
    description: str | None = None,
    orientation: OrientationEstimator | None = None,
    catalogue: Any = None,
) -> Grounding:
    """Ground ``prompt`` (``"object"`` or ``"object: region"``) in the frames; see the module doc.

    ``description`` conditions the direction (default: the region's catalogue description when a
    ``catalogue`` is given, else the prompt). Raises :class:`GroundingError` when it is not in view.
    """
    obj, _, reg = (s.strip() for s in prompt.partition(":"))
    if catalogue is not None:
        entry, region = resolve_prompt(catalogue, prompt)
        obj, reg = entry.name, region.name if region else ""
        description = description or (region.description if region else entry.description or entry.name)
    pts = region_points(frames, segmenter, prompt)
    return ground_points(
        pts, object_name=obj, region=reg or None, description=description or prompt, orientation=orientation
    )


__all__ = [
    "UP",
    "GeometricOrientation",
    "Grounding",
    "GroundingError",
    "OrientationEstimator",
    "RegionPoints",
    "SofarOrientation",
    "fit_circle",
    "get_orientation",
    "ground",
    "ground_points",
    "is_opening",
    "largest_cluster",
    "region_frame",
    "region_points",
    "weighted_percentile",
]
