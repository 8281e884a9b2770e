"""The deformation fit's inner loops, compiled (Numba): the skinning blend and the normal equations.

Every Gauss-Newton step blends a few hundred points by their four nodes' motions (three times a step) and the
whole template once, then sums the normal equations. Each residual row touches a few nodes (an observed point's
four skinning nodes, an edge's two), so JᵀJ is a sum of small 6×6 blocks at node pairs; written as NumPy array
products, the assembly multiplied out mostly zeros (the point rows through a rows × 4K Gram matrix of per-node
features mapped to 6×6 blocks, the plane rows through a dense rows × 6K Jacobian). These loops add only the
non-zero blocks, in closed form for the point rows. Measured on one step of a snake frame (256 correspondences,
39 colour matches, 254 plane rows, 96 edges, 24 nodes; one BLAS thread; min of 7 × 400 calls), NumPy against
compiled: the normal equations 1.41 against 0.17 ms, the blend of 256 points 0.088 against 0.007 ms, the
template's 1024 points and normals 0.108 against 0.024 ms; the same to 1e-14 (a whole step's nodes to 9e-15 m).

``cache=True``: compiled once per machine (about 2.5 s), then loaded from Numba's cache (0.25 s, at the grasp's
first fit). The kernels do not check bounds: :mod:`.deform` checks the node indices where it makes them (``_skin``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dualmanip.types import FloatArray


@njit(cache=True, nogil=True)
def blend(
    x: FloatArray, nodes: np.ndarray, w: FloatArray, R: FloatArray, g: FloatArray, centres: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Blended positions (n, 3) of template-frame points ``x`` (n, 3) under their ``nodes`` (n, k) int64 with
    weights ``w`` (n, k), and the lever arms (n, k, 3) R_q (x − g_q) about the nodes' ``centres`` (K, 3):
    y = Σ_q w_q (R_q (x − g_q) + c_q). ``R`` (K, 3, 3), ``g`` (K, 3): the nodes' rotations and rest positions."""
    n, k = w.shape
    y = np.zeros((n, 3))
    arm = np.empty((n, k, 3))
    for i in range(n):
        for a in range(k):
            q = nodes[i, a]
            d0, d1, d2 = x[i, 0] - g[q, 0], x[i, 1] - g[q, 1], x[i, 2] - g[q, 2]
            for j in range(3):
                v = R[q, j, 0] * d0 + R[q, j, 1] * d1 + R[q, j, 2] * d2
                arm[i, a, j] = v
                y[i, j] += w[i, a] * (v + centres[q, j])
    return y, arm


@njit(cache=True, nogil=True)
def skin(
    V: FloatArray, N: FloatArray, nodes: np.ndarray, w: FloatArray, R: FloatArray, t: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The template's points ``V`` (M, 3) and unit normals ``N`` (M, 3) under the nodes' motions ``R`` (K, 3, 3),
    ``t`` (K, 3), each point by its ``nodes`` (M, k) int64 with weights ``w`` (M, k): the blended linear map
    A = Σ_q w_q R_q takes the point to A v + Σ_q w_q t_q and the normal to A n, renormalised."""
    M, k = w.shape
    Vo = np.empty((M, 3))
    No = np.empty((M, 3))
    A = np.empty((3, 3))
    for i in range(M):
        A[:] = 0.0
        s0 = s1 = s2 = 0.0
        for a in range(k):
            q, wa = nodes[i, a], w[i, a]
            for j in range(3):
                for l in range(3):
                    A[j, l] += wa * R[q, j, l]
            s0 += wa * t[q, 0]
            s1 += wa * t[q, 1]
            s2 += wa * t[q, 2]
        n0 = A[0, 0] * N[i, 0] + A[0, 1] * N[i, 1] + A[0, 2] * N[i, 2]
        n1 = A[1, 0] * N[i, 0] + A[1, 1] * N[i, 1] + A[1, 2] * N[i, 2]
        n2 = A[2, 0] * N[i, 0] + A[2, 1] * N[i, 1] + A[2, 2] * N[i, 2]
        norm = max(np.sqrt(n0 * n0 + n1 * n1 + n2 * n2), 1e-12)
        No[i, 0], No[i, 1], No[i, 2] = n0 / norm, n1 / norm, n2 / norm
        Vo[i, 0] = A[0, 0] * V[i, 0] + A[0, 1] * V[i, 1] + A[0, 2] * V[i, 2] + s0
        Vo[i, 1] = A[1, 0] * V[i, 0] + A[1, 1] * V[i, 1] + A[1, 2] * V[i, 2] + s1
        Vo[i, 2] = A[2, 0] * V[i, 0] + A[2, 1] * V[i, 1] + A[2, 2] * V[i, 2] + s2
    return Vo, No


@njit(cache=True, nogil=True)
def add_point_rows(
    H: FloatArray, g: FloatArray, nodes: np.ndarray, u: FloatArray, arm: FloatArray, r: FloatArray, weight: float
) -> None:
    """Add to ``H`` (6K, 6K) and ``g`` (6K,) the point-to-point rows of ``weight`` · |Σ_q u_iq (ω_q × arm_iq + δ_q)
    + r_i|²: point i's rows at node q are u_iq [−[a]×, I] (a = arm_iq), so the block at nodes (q, p) is
    u_iq u_ip [(a·b) I − b aᵀ, [a]×; −[b]×, I] (b = arm_ip) and Jᵀr at q is u_iq [a × r_i; r_i].
    ``nodes`` (n, k) int64, ``u`` (n, k), ``arm`` (n, k, 3), ``r`` (n, 3): C-contiguous float64."""
    n, k = u.shape
    for i in range(n):
        r0, r1, r2 = r[i, 0], r[i, 1], r[i, 2]
        for a in range(k):
            ua = weight * u[i, a]
            if ua == 0.0:
                continue
            A = 6 * nodes[i, a]
            x0, x1, x2 = arm[i, a, 0], arm[i, a, 1], arm[i, a, 2]
            g[A] += ua * (x1 * r2 - x2 * r1)
            g[A + 1] += ua * (x2 * r0 - x0 * r2)
            g[A + 2] += ua * (x0 * r1 - x1 * r0)
            g[A + 3] += ua * r0
            g[A + 4] += ua * r1
            g[A + 5] += ua * r2
            for b in range(k):
                c = ua * u[i, b]
                if c == 0.0:
                    continue
                B = 6 * nodes[i, b]
                y0, y1, y2 = arm[i, b, 0], arm[i, b, 1], arm[i, b, 2]
                d = c * (x0 * y0 + x1 * y1 + x2 * y2)
                # rotation-rotation: (a·b) I − b aᵀ
                H[A, B] += d - c * y0 * x0
                H[A, B + 1] -= c * y0 * x1
                H[A, B + 2] -= c * y0 * x2
                H[A + 1, B] -= c * y1 * x0
                H[A + 1, B + 1] += d - c * y1 * x1
                H[A + 1, B + 2] -= c * y1 * x2
                H[A + 2, B] -= c * y2 * x0
                H[A + 2, B + 1] -= c * y2 * x1
                H[A + 2, B + 2] += d - c * y2 * x2
                # rotation-translation: [a]×
                H[A, B + 4] -= c * x2
                H[A, B + 5] += c * x1
                H[A + 1, B + 3] += c * x2
                H[A + 1, B + 5] -= c * x0
                H[A + 2, B + 3] -= c * x1
                H[A + 2, B + 4] += c * x0
                # translation-rotation: −[b]×
                H[A + 3, B + 1] += c * y2
                H[A + 3, B + 2] -= c * y1
                H[A + 4, B] -= c * y2
                H[A + 4, B + 2] += c * y0
                H[A + 5, B] += c * y1
                H[A + 5, B + 1] -= c * y0
                # translation-translation: I
                H[A + 3, B + 3] += c
                H[A + 4, B + 4] += c
                H[A + 5, B + 5] += c


@njit(cache=True, nogil=True)
def add_dense_rows(
    H: FloatArray, g: FloatArray, nodes: np.ndarray, vals: FloatArray, r: FloatArray, weight: float
) -> None:
    """Add to ``H`` and ``g`` rows given by their 6-vectors at each node: group i's row a has ``vals[i, a, q]`` at
    node ``nodes[i, q]``'s six columns and residual ``r[i, a]``, weighted by ``weight``. ``nodes`` (G, k) int64,
    ``vals`` (G, a, k, 6), ``r`` (G, a): C-contiguous float64."""
    G, rows, k, _ = vals.shape
    for i in range(G):
        for a in range(rows):
            wr = weight * r[i, a]
            for p in range(k):
                A = 6 * nodes[i, p]
                for s in range(6):
                    v = vals[i, a, p, s]
                    if v == 0.0:
                        continue
                    g[A + s] += v * wr
                    wv = weight * v
                    for q in range(k):
                        B = 6 * nodes[i, q]
                        for t in range(6):
                            H[A + s, B + t] += wv * vals[i, a, q, t]
