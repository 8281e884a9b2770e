"""Point sets of segmented regions: gathering them from camera frames and their robust frames.

Each camera's masked points are reduced to their largest connected cluster (drops depth speckle and
detached parts such as the bracket posts beside a PCIe slot's groove), fused, and every point weighted by
1 / z^2, the inverse of the stereo depth error's standard deviation (a close wrist view counts more than
the far fixed view, yet the far view still fills in what the close one misses).

:func:`region_frame` gives a robust frame (see :class:`RegionFrame`):

* ``normal``: for a surface-like set (least principal variance under a tenth of the middle one) its
  least-variance principal axis (a seat's or a plate's normal), signed up (+z world; the robot knows
  gravity); for a volume (a bucket seen from two sides, a figurine, a slot's housing) the vertical;
* ``major`` / ``minor``: in the plane across the normal, the principal axes for an elongated set, and for
  a squarish one (whose principal axes are arbitrary: a square seat) the orientation that minimises the
  points' fourth moment, which aligns with a rectangle's sides; major the longer side;
* the centre: the middle of the trimmed (2–98 %, weighted) extent in that frame, which unlike the mean is
  not dragged towards whichever side the cameras happen to see.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from dualmanip.errors import InvalidInputError
from dualmanip.pointcloud import backproject
from dualmanip.semantic.segmentation import Segmenter
from dualmanip.types import CameraFrame, FloatArray

MIN_POINTS = 15
CLUSTER_VOXEL_M = 0.004
TRIM = (2.0, 98.0)
FLAT_RATIO = 0.1  # least / middle principal variance below this: the points form a surface with a normal
ELONGATED_RATIO = 2.0  # in-plane variance ratio above which the principal axes orient the region
UP = np.array([0.0, 0.0, 1.0])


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
        cloud = backproject(f, mask, stride=stride, colour=False)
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


def principal_axes(points: FloatArray, weights: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The weighted mean of (N, 3) points, their principal variances (ascending) and axes (columns)."""
    p, w = np.asarray(points, float), np.asarray(weights, float)
    mean = (w @ p) / w.sum()
    d = p - mean
    lam, vecs = np.linalg.eigh((d * w[:, None]).T @ d / w.sum())
    return mean, lam, vecs


def region_frame(points: FloatArray, weights: FloatArray | None = None) -> RegionFrame:
    """The robust frame of (N, 3) points (see the module doc); ``weights`` default to 1."""
    p = np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < MIN_POINTS or not np.all(np.isfinite(p)):
        raise GroundingError(f"need at least {MIN_POINTS} finite (N, 3) points to estimate a frame, got {p.shape}")
    w = np.ones(len(p)) if weights is None else np.asarray(weights, float)
    mean, lam, vecs = principal_axes(p, w)
    d = p - mean
    normal = vecs[:, 0]
    if lam[0] > FLAT_RATIO * lam[1]:
        normal = UP.copy()  # a volume (a bucket, a figurine), not a surface: its "normal" is the vertical
    elif abs(normal @ UP) > 1e-3:
        normal = normal * np.sign(normal @ UP)
    else:
        normal = normal * np.sign(normal[np.argmax(np.abs(normal))])
    # In-plane axes: the principal axes of the points' spread across the normal for an elongated set; for a
    # squarish one (where those are arbitrary) the rectangle orientation that minimises the fourth moment of
    # the points' coordinates, sum(u^4 + v^4) = sum r^4 (3 + cos 4(phi - theta)) / 4: closed form below.
    e1 = vecs[:, 2] - (vecs[:, 2] @ normal) * normal
    if np.linalg.norm(e1) < 1e-6:
        e1 = vecs[:, 1] - (vecs[:, 1] @ normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = np.stack([d @ e1, d @ e2], axis=1)
    c2 = (uv * w[:, None]).T @ uv / w.sum()
    l2, v2 = np.linalg.eigh(c2)
    if l2[1] > ELONGATED_RATIO * l2[0]:
        theta = float(np.arctan2(v2[1, 1], v2[0, 1]))
    else:
        z = (uv[:, 0] - (w @ uv[:, 0]) / w.sum()) + 1j * (uv[:, 1] - (w @ uv[:, 1]) / w.sum())
        theta = float((np.angle(np.sum(w * z**4)) - np.pi) / 4.0)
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
