"""Oriented surface normals of an observed cloud, for the encoder's orientation-aware input (``NetConfig.normals``).

A point's normal is the least-variance direction of its ``k`` nearest neighbours (PCA), turned toward the
camera that saw the point: a visible surface faces its camera, so that sign is the outward one, on a partial
view as on a thin part. (A viewpoint-free rule, away from a wider neighbourhood's centroid, got the sign
right for only 60-70 % of the snake's and the toy's points: a narrow strip of visible surface has its centroid
beside the point, not inside the object.) ``k`` is for 1024 points and scales with the point count, so a
512-point training view and a 1024-point run-time cloud look at the same patch of surface. The template's
normals are its own (exact, outward).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dualmanip.errors import InvalidInputError
from dualmanip.types import FloatArray

K_NORMAL = 12  # neighbours for 1024 points


def normal_neighbours(n_points: int) -> int:
    """How many nearest neighbours (the point itself included) a cloud of ``n_points`` fits its normals to."""
    return int(min(n_points, max(4, round(K_NORMAL * n_points / 1024))))


@njit(cache=True, nogil=True)
def smallest_eigenvectors(C: FloatArray) -> FloatArray:
    """(N, 3) unit eigenvectors of the smallest eigenvalues of symmetric (N, 3, 3) matrices, in closed form:
    the eigenvalue from the trigonometric solution of the characteristic cubic, the vector as the largest
    cross product of two rows of ``C − λI``. Compiled (Numba): 0.071 ms for a snake frame's 1024 matrices, against
    0.23 ms for the same closed form as NumPy array expressions (batched ``numpy.linalg.eigh``: 3-5x more)."""
    n = C.shape[0]
    out = np.zeros((n, 3))
    for i in range(n):
        a, b, c = C[i, 0, 0], C[i, 1, 1], C[i, 2, 2]
        d, e, f = C[i, 0, 1], C[i, 1, 2], C[i, 0, 2]
        q = (a + b + c) / 3
        aq, bq, cq = a - q, b - q, c - q
        # Clamped so that p³ below stays a normal float: a zero matrix (a neighbourhood of one repeated point) then
        # gives a zero vector, not NaN.
        p = np.sqrt(max((aq * aq + bq * bq + cq * cq + 2 * (d * d + e * e + f * f)) / 6, 1e-200))
        det = (aq * (bq * cq - e * e) - d * (d * cq - e * f) + f * (d * e - bq * f)) / (p * p * p)
        lam = q + 2 * p * np.cos(np.arccos(min(max(det / 2, -1.0), 1.0)) / 3 + 2 * np.pi / 3)
        A, B, Cc = a - lam, b - lam, c - lam  # C − λI has rows (A, d, f), (d, B, e), (f, e, Cc)
        best, size = -1.0, 0.0
        for u0, u1, u2 in (
            (d * e - f * B, f * d - A * e, A * B - d * d),  # row 0 × row 1
            (d * Cc - f * e, f * f - A * Cc, A * e - d * f),  # row 0 × row 2
            (B * Cc - e * e, e * f - d * Cc, d * e - B * f),  # row 1 × row 2
        ):
            size = u0 * u0 + u1 * u1 + u2 * u2
            if size > best:
                best = size
                s = np.sqrt(max(size, 1e-300))
                out[i, 0], out[i, 1], out[i, 2] = u0 / s, u1 / s, u2 / s
    return out


@njit(cache=True, nogil=True)
def _scatter_kernel(pts: FloatArray, neighbours: np.ndarray) -> FloatArray:
    n, k = neighbours.shape
    out = np.empty((n, 3, 3))
    for i in range(n):
        sx = sy = sz = xx = yy = zz = xy = yz = xz = 0.0
        for a in range(k):
            j = neighbours[i, a]
            x, y, z = pts[j, 0] - pts[i, 0], pts[j, 1] - pts[i, 1], pts[j, 2] - pts[i, 2]  # about the point
            sx += x
            sy += y
            sz += z
            xx += x * x
            yy += y * y
            zz += z * z
            xy += x * y
            yz += y * z
            xz += x * z
        out[i, 0, 0], out[i, 1, 1], out[i, 2, 2] = xx - sx * sx / k, yy - sy * sy / k, zz - sz * sz / k
        out[i, 0, 1] = out[i, 1, 0] = xy - sx * sy / k
        out[i, 1, 2] = out[i, 2, 1] = yz - sy * sz / k
        out[i, 0, 2] = out[i, 2, 0] = xz - sx * sz / k
    return out


def _scatter(pts: FloatArray, neighbours: np.ndarray) -> FloatArray:
    """(N, 3, 3) scatter matrices of each point's neighbourhood ``neighbours`` (N, k), about the neighbourhood's
    mean, each neighbour taken about the point first. Compiled (Numba): 0.044 ms for a snake frame's 1024 points and
    k = 12, against 0.33 ms for six products of (N, k) coordinate planes in NumPy (0.87 ms for batched 3 x k by
    k x 3 products)."""
    nb = np.ascontiguousarray(neighbours, np.int64)
    if nb.size and (nb.min() < 0 or nb.max() >= len(pts)):  # the kernel does not check bounds
        raise InvalidInputError(f"neighbour indices must lie in [0, {len(pts)}) (a non-finite point's query?)")
    return _scatter_kernel(np.ascontiguousarray(pts, np.float64), nb)


def estimate_normals(
    points_m: FloatArray, viewpoints_m: FloatArray, *, neighbours: np.ndarray | None = None
) -> FloatArray:
    """(N, 3) unit normals of ``points_m`` (N, 3), each turned toward its viewpoint (``viewpoints_m``: (N, 3)
    per point, or (3,) for all). ``neighbours``: (N, ≥ k) nearest-neighbour indices, nearest first, when the
    caller has them already (the encoder's); else they are queried here."""
    pts = np.ascontiguousarray(points_m, dtype=np.float64)
    n = len(pts)
    if pts.ndim != 2 or pts.shape[1] != 3 or n < 4:
        raise InvalidInputError(f"normals need an (N >= 4, 3) cloud, got {pts.shape}")
    vp = np.asarray(viewpoints_m, dtype=np.float64)
    if vp.shape not in ((3,), pts.shape) or not np.isfinite(vp).all():
        raise InvalidInputError(f"viewpoints must be (3,) or {pts.shape} and finite, got {vp.shape}")
    k = normal_neighbours(n)
    if neighbours is None:
        from pykdtree.kdtree import KDTree

        neighbours = KDTree(pts).query(pts, k=k)[1].reshape(n, k)
    elif np.shape(neighbours)[1] < k:
        raise InvalidInputError(f"normals of {n} points fit {k} neighbours; {np.shape(neighbours)[1]} given")
    normal = smallest_eigenvectors(_scatter(pts, np.ascontiguousarray(np.asarray(neighbours)[:, :k])))
    to_view = vp - pts
    # A neighbourhood with no spread (a sparse cloud resampled with repeats to the network's point count) has no
    # normal: it faces its camera.
    flat = np.einsum("ni,ni->n", normal, normal) < 0.25
    normal[flat] = (to_view / np.maximum(np.linalg.norm(to_view, axis=-1, keepdims=True), 1e-12))[flat]
    normal[np.einsum("ni,ni->n", normal, to_view) < 0] *= -1
    return normal
