"""Interaction grounding: a region's masks → its 3-D interaction point p and direction v (the paper's p_i, v_i).

Pipeline for one region (or whole object): the segmenter's mask in every camera → world points, each
camera's points reduced to their largest connected cluster (drops depth speckle and detached parts such
as the bracket posts beside a PCIe slot's groove) → fused, every point weighted by 1 / z^2, the inverse of
the stereo depth error's standard deviation (a close wrist view counts more than the far fixed view, yet
the far view still fills in what the close one misses) → a robust frame:

* ``normal``: for a surface-like set (least principal variance under a tenth of the middle one) its
  least-variance principal axis (a seat's or a plate's normal), signed up (+z world; the robot knows
  gravity); for a volume (a bucket seen from two sides, a figurine, a slot's housing) the vertical;
* ``major`` / ``minor``: the sides of the smallest trimmed bounding rectangle in the plane across the
  normal (PCA cannot orient a square seat; the rectangle can), major the longer;
* the **robust centroid** ``point_world_m``: the centre of the trimmed (2–98 %, weighted) extent in that
  frame, which unlike the mean is not dragged towards whichever side the cameras happen to see; for an
  elongated region (a slot) its across-the-axis coordinate is the median of its centre line instead;
* for an **opening** (a description naming an opening, open top, rim or mouth) the point is instead the
  centre of a circle fitted to the rim band (the top 1.5 cm of the region), at rim height: the visible
  walls of a container are one-sided, its rim is seen nearly all round;
* heights in world z: ``top_z_m`` (98 %), ``base_z_m`` (2 %) and ``support_z_m`` (the most populated
  horizontal level: a container's floor, a seat's surface, a slot's rail tops).

The direction v comes from an :class:`OrientationEstimator`: the embedded :class:`GeometricOrientation`
(principal axis for slots, edges and elongated parts; the normal for seats and openings) or the Sofar
adaptor :class:`SofarOrientation` (needs Sofar installed).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from dualmanip.errors import ConfigError, InvalidInputError, UnknownNameError
from dualmanip.semantic.segmentation import Segmenter, resolve_prompt
from dualmanip.sim.cameras import backproject
from dualmanip.types import CameraFrame, FloatArray

MIN_POINTS = 15
CLUSTER_VOXEL_M = 0.004
TRIM = (2.0, 98.0)
FLAT_RATIO = 0.1  # least / middle principal variance below this: the points form a surface with a normal
UP = np.array([0.0, 0.0, 1.0])
# Words of a region description that make its interaction direction an axis along it, not its normal.
AXIS_CUES = frozenset("slot groove edge rail connector contacts bar stick handle axis along length tab".split())
OPENING_CUES = frozenset("opening open rim mouth".split())
RIM_BAND_M = 0.015
SKEW_MIN_M = 0.002


class GroundingError(InvalidInputError):
    """A region could not be grounded: not in view, or too few points to estimate a frame."""


@dataclass(frozen=True)
class RegionPoints:
    """Fused world points (N, 3) of one region, their weights (N,) and how many cameras saw it."""

    points_world_m: FloatArray
    weights: FloatArray
    camera_count: int
    raw_mean_world_m: FloatArray | None = None  # mean of every masked point, before the cluster step

    def __len__(self) -> int:
        return int(self.points_world_m.shape[0])


@dataclass(frozen=True)
class RegionFrame:
    """Robust frame of a point set: ``axes`` (3, 3) columns (major, minor, normal), right-handed."""

    centre_world_m: FloatArray
    axes_world: FloatArray
    half_extent_m: FloatArray
    skew_m: float  # (raw mean - robust centre) · major: which end of the long axis has more stuff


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
def largest_cluster(points: FloatArray, voxel_m: float = CLUSTER_VOXEL_M, *, planar: bool = False) -> NDArray[np.bool_]:
    """Boolean selection of the points in the largest 26-connected cluster of ``voxel_m`` voxels.

    ``planar``: cluster the points' horizontal positions only (8-connected cells), so parts stacked on one
    another (a latch tower on its slot, whose vertical faces the depth sensor drops) stay together."""
    n = points.shape[0]
    if n < 2:
        return np.ones(n, bool)
    pts = np.asarray(points, float)
    if planar:
        pts = np.column_stack([pts[:, 0], pts[:, 1], np.zeros(n)])
    idx = np.floor(pts / voxel_m).astype(np.int64)
    idx -= idx.min(axis=0)
    dims = idx.max(axis=0) + 3
    keys = ((idx[:, 0] + 1) * dims[1] + idx[:, 1] + 1) * dims[2] + idx[:, 2] + 1
    vox, inverse = np.unique(keys, return_inverse=True)
    rows, cols = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                off = (dx * dims[1] + dy) * dims[2] + dz
                if off <= 0:
                    continue
                j = np.searchsorted(vox, vox + off)
                hit = (j < vox.size) & (vox[np.minimum(j, vox.size - 1)] == vox + off)
                rows.append(np.flatnonzero(hit))
                cols.append(j[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(r.size), (r, c)), shape=(vox.size, vox.size))
    _, label = connected_components(graph, directed=False)
    counts = np.bincount(label[inverse])
    return label[inverse] == int(np.argmax(counts))


def region_points(
    frames: Mapping[str, CameraFrame] | Sequence[CameraFrame],
    segmenter: Segmenter,
    prompt: str,
    *,
    stride: int = 1,
    cluster: bool = True,
) -> RegionPoints:
    """The region's points over every camera: per camera its largest cluster, weighted by 1 / z^2.

    ``cluster=False`` keeps every masked point: for an object held up in front of a camera, where nothing
    detached belongs to the mask but the fingers may cut a thin region in two."""
    seq = list(frames.values()) if isinstance(frames, Mapping) else list(frames)
    pts, wts, raw, cams = [], [], [], 0
    for f in seq:
        mask = segmenter.segment(f, prompt).mask
        cloud = backproject(f, mask, stride=stride)
        if len(cloud) < MIN_POINTS:
            continue
        p = cloud.points_world_m
        z = (p - f.T_world_cam[:3, 3]) @ f.T_world_cam[:3, 2]  # optical-axis depth of each point
        # Cells of 2.5 pixel footprints (at least 4 mm): a far, sparse view stays in one piece, while a
        # detached part 1 cm away (the bracket posts beside a PCIe groove) is cut off in a close view.
        voxel = max(CLUSTER_VOXEL_M, 2.5 * float(np.median(z)) / f.intrinsics.fx)
        keep = largest_cluster(p, voxel, planar=True) if cluster else np.ones(len(p), bool)
        raw.append(p)
        pts.append(p[keep])
        wts.append(1.0 / np.maximum(z[keep], 0.05) ** 2)
        cams += 1
    if not pts:
        return RegionPoints(np.zeros((0, 3)), np.zeros(0), 0)
    w = np.concatenate(wts)
    return RegionPoints(np.concatenate(pts), w / w.max(), cams, np.concatenate(raw).mean(axis=0))


def weighted_percentile(x: FloatArray, w: FloatArray, q: float | Sequence[float]) -> FloatArray:
    """Percentiles ``q`` (0–100) of samples ``x`` (N,) with weights ``w`` (N,)."""
    order = np.argsort(x)
    xs, cw = x[order], np.cumsum(w[order])
    cw = (cw - 0.5 * w[order]) / cw[-1]
    return np.interp(np.asarray(q, float) / 100.0, cw, xs)


def _trimmed_range(x: FloatArray, w: FloatArray) -> tuple[float, float]:
    lo, hi = weighted_percentile(x, w, TRIM)
    return float(lo), float(hi)


def region_frame(points: FloatArray, weights: FloatArray | None = None) -> RegionFrame:
    """The robust frame of (N, 3) points (see the module doc); ``weights`` default to 1."""
    p = np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < MIN_POINTS or not np.all(np.isfinite(p)):
        raise GroundingError(f"need at least {MIN_POINTS} finite (N, 3) points to estimate a frame, got {p.shape}")
    w = np.ones(len(p)) if weights is None else np.asarray(weights, float)
    mean = (w @ p) / w.sum()
    d = p - mean
    cov = (d * w[:, None]).T @ d / w.sum()
    lam, vecs = np.linalg.eigh(cov)  # ascending
    normal = vecs[:, 0]
    if lam[0] > FLAT_RATIO * lam[1]:
        normal = UP.copy()  # a volume (a bucket, a figurine), not a surface: its "normal" is the vertical
    elif abs(normal @ UP) > 1e-3:
        normal = normal * np.sign(normal @ UP)
    else:
        normal = normal * np.sign(normal[np.argmax(np.abs(normal))])
    # Smallest trimmed bounding rectangle across the normal: coarse 2-degree search, then 0.2-degree.
    e1 = vecs[:, 2] - (vecs[:, 2] @ normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = np.stack([d @ e1, d @ e2], axis=1)

    def area(theta: float) -> float:
        c, s = np.cos(theta), np.sin(theta)
        a = _trimmed_range(uv @ np.array([c, s]), w)
        b = _trimmed_range(uv @ np.array([-s, c]), w)
        return (a[1] - a[0]) * (b[1] - b[0])

    coarse = np.deg2rad(np.arange(0.0, 90.0, 2.0))
    t0 = coarse[int(np.argmin([area(t) for t in coarse]))]
    fine = t0 + np.deg2rad(np.arange(-2.0, 2.01, 0.2))
    theta = fine[int(np.argmin([area(t) for t in fine]))]
    u = np.cos(theta) * e1 + np.sin(theta) * e2
    v = np.cross(normal, u)
    (ul, uh), (vl, vh), (nl, nh) = (_trimmed_range(d @ a, w) for a in (u, v, normal))
    if vh - vl > uh - ul:  # major = the longer side
        u, v = v, -u
        (ul, uh), (vl, vh) = (vl, vh), (-uh, -ul)
    centre = mean + u * (ul + uh) / 2 + v * (vl + vh) / 2 + normal * (nl + nh) / 2
    axes = np.stack([u, v, normal], axis=1)
    half = np.array([uh - ul, vh - vl, nh - nl]) / 2
    return RegionFrame(centre, axes, half, float((mean - centre) @ u))


# -- orientation ------------------------------------------------------------------------------------------
@runtime_checkable
class OrientationEstimator(Protocol):
    """The task-conditioned direction of a region: ``orient(points (N, 3) world, description) -> (3,) unit``."""

    @property
    def name(self) -> str: ...

    def orient(self, points: FloatArray, description: str) -> FloatArray: ...


def _words(text: str) -> set[str]:
    return {w.strip(".,;:()'\"").lower() for w in text.split()}


def wants_axis(description: str) -> bool:
    """Whether a region description asks for an axis along the region (slot, edge …) rather than a normal."""
    return bool(_words(description) & AXIS_CUES)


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


@dataclass(frozen=True)
class GeometricOrientation:
    """Embedded orientation: the principal axis for slots, edges and elongated parts, else the normal.

    An axis is signed towards the end with more of the region (the bracket end of a PCIe slot); a normal
    points up. ``weights`` (N,) may weight the points (see :func:`region_points`)."""

    @property
    def name(self) -> str:
        return "geometric"

    def orient(self, points: FloatArray, description: str, weights: FloatArray | None = None) -> FloatArray:
        frame = region_frame(points, weights)
        if wants_axis(description):
            axis = frame.axes_world[:, 0]
            return axis * (1.0 if frame.skew_m >= 0 else -1.0)
        return frame.axes_world[:, 2]


SOFAR_ENV = "DUALMANIP_SOFAR_PATH"


class SofarOrientation:
    """Adaptor for Sofar (semantic orientation from language); this build has no Sofar bridge.

    The interface is :meth:`orient` (world points and a region description → a unit vector in the world
    frame). Constructing it raises :class:`ConfigError` unless Sofar is installed (``import sofar``) and
    ``DUALMANIP_SOFAR_PATH`` (or ``path``) points at its checkpoint; even then :meth:`orient` raises until
    the bridge to Sofar's inference API is written, so nothing silently falls back to the embedded one.
    """

    def __init__(self, path: str | os.PathLike[str] | None = None) -> None:
        where = path if path is not None else os.environ.get(SOFAR_ENV)
        try:
            import sofar  # type: ignore[import-not-found]  # noqa: F401
        except ImportError:
            raise ConfigError(
                "the Sofar orientation model is not installed: install Sofar (github.com/qizekun/SoFar) in this "
                f"environment and set {SOFAR_ENV} to its checkpoint, or use the 'geometric' orientation"
            ) from None
        if not where or not os.path.exists(where):
            raise ConfigError(f"Sofar is installed but {SOFAR_ENV} does not name its checkpoint (got {where!r})")
        self.path = str(where)

    @property
    def name(self) -> str:
        return "sofar"

    def orient(self, points: FloatArray, description: str) -> FloatArray:
        raise ConfigError(
            "the Sofar adaptor has no inference bridge in this build; use the 'geometric' orientation estimator"
        )


ORIENTATIONS: dict[str, Callable[..., OrientationEstimator]] = {
    "geometric": GeometricOrientation,
    "sofar": SofarOrientation,
}


def get_orientation(name: str, **kwargs: Any) -> OrientationEstimator:
    if name not in ORIENTATIONS:
        raise UnknownNameError("orientation estimator", name, ORIENTATIONS)
    return ORIENTATIONS[name](**kwargs)


# -- grounding ----------------------------------------------------------------------------------------------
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
