"""Rigid-body geometry shared by every part of the package: transforms, rotations, Kabsch, PCA normals,
and the signed distance to MuJoCo's primitive shapes.

One implementation of each (NumPy/SciPy only). Frames follow the package's convention: ``T_a_b`` maps
points from frame ``b`` to frame ``a``; SI units.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dualmanip.types import FloatArray


def make_T(R: FloatArray, t: FloatArray) -> FloatArray:
    """4x4 transform from a 3x3 rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_T(T: FloatArray) -> FloatArray:
    """Inverse of a rigid 4x4 transform."""
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def transform_points(T: FloatArray, points: FloatArray) -> FloatArray:
    """Apply a 4x4 transform to (N, 3) points."""
    return points @ T[:3, :3].T + T[:3, 3]


def rotation_angle_rad(R_a: FloatArray, R_b: FloatArray) -> float:
    """Geodesic angle between two rotations."""
    cos = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def random_rotation(rng: np.random.Generator) -> FloatArray:
    return Rotation.random(random_state=rng).as_matrix()


def swing_of(R: FloatArray, axis: FloatArray) -> FloatArray:
    """The swing part of rotation ``R`` in its swing–twist decomposition about the unit ``axis`` (both in one
    frame): ``R = swing @ twist`` with ``twist`` a rotation about ``axis`` and ``swing`` a rotation about an
    axis perpendicular to it. ``swing`` moves ``axis`` where ``R`` does; it is ``R`` with the spin about the
    axis removed — the part of a capsule's motion a depth camera can see."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    rot = Rotation.from_matrix(R)
    x, y, z, w = rot.as_quat()
    proj = np.dot([x, y, z], a) * a
    twist = np.array([*proj, w])
    n = np.linalg.norm(twist)
    if n < 1e-12:  # a half-turn about a perpendicular axis: no twist to remove
        return np.asarray(R, float)
    return (rot * Rotation.from_quat(twist / n).inv()).as_matrix()


def weighted_rigid_fit(
    ref_m: FloatArray, now_m: FloatArray, weights: FloatArray, *, R_prior: FloatArray | None = None, prior: float = 0.0
) -> FloatArray:
    """4x4 rigid ``T`` minimising Σ wᵢ |T·refᵢ − nowᵢ|² − 2·prior·tr(Rᵀ R_prior) (weighted Kabsch; weights ≥ 0, not
    all zero).

    The prior term (m²) is a MAP rotation prior around ``R_prior`` (e.g. the last pose): about an axis the
    points barely span (the roll of a thin object seen through a few keypoints) the data say little and
    the prior holds, about the others the data win. prior = σ_point² / (2 σ_rot²) · Σw for a point noise
    σ_point (m) and a rotation step std σ_rot (rad)."""
    total = max(float(weights.sum()), 1e-12)
    w = weights / total
    ms, md = w @ ref_m, w @ now_m
    H = ((ref_m - ms) * w[:, None]).T @ (now_m - md)
    if R_prior is not None and prior > 0:
        H = H + prior / total * R_prior.T  # tr(Rᵀ R_prior) = tr(R_prior Rᵀ): the same SVD problem
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, md - R @ ms
    return T


def yaw_matrix(yaw_rad: float) -> FloatArray:
    """3x3 rotation by ``yaw_rad`` about the world (table) z axis."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pca_normals(
    points_m: FloatArray, k: int, *, toward_m: FloatArray | None = None, outward: bool = False
) -> FloatArray:
    """(N, 3) unit normals of ``points_m`` (N, 3): the smallest principal axis of each point's ``k`` nearest
    neighbours (k clamped to [3, N]). Unoriented by default; turned toward ``toward_m`` (a camera position,
    (3,)) when given, else away from the cloud's centroid when ``outward``."""
    k = int(min(max(k, 3), len(points_m)))
    _, idx = cKDTree(points_m).query(points_m, k=k)
    nb = points_m[idx.reshape(len(points_m), k)]
    nb = nb - nb.mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    n = vecs[:, :, 0]  # eigenvector of the smallest eigenvalue
    if toward_m is not None or outward:
        ref = (np.asarray(toward_m, float) - points_m) if toward_m is not None else points_m - points_m.mean(axis=0)
        n = n * np.where(np.einsum("ij,ij->i", n, ref) < 0, -1.0, 1.0)[:, None]
    return n


def look_at_rotation(eye: FloatArray, target: FloatArray, up: FloatArray | None = None) -> FloatArray:
    """Rotation whose columns are a MuJoCo camera's x (right), y (up) and z (backwards) axes.

    A MuJoCo camera looks along its -z axis with +y up in the image.
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking along `up`: pick any perpendicular
        right = np.cross(forward, np.array([1.0, 0.0, 0.0]))
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    return np.stack([right, cam_up, -forward], axis=1)


def xyaxes_attr(R: FloatArray) -> str:
    """MJCF ``xyaxes`` attribute for a rotation (its first two columns)."""
    return " ".join(f"{v:.6f}" for v in np.concatenate([R[:, 0], R[:, 1]]))


def geom_sdf(gtype: int, size: FloatArray, p: FloatArray) -> FloatArray:
    """Signed distance (m) of (N, 3) points in a primitive geom's own frame (MuJoCo size convention)."""
    if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        return np.linalg.norm(p, axis=1) - size[0]
    if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        z = np.clip(p[:, 2], -size[1], size[1])
        return np.linalg.norm(p - np.stack([0 * z, 0 * z, z], axis=1), axis=1) - size[0]
    if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        d = np.stack([np.linalg.norm(p[:, :2], axis=1) - size[0], np.abs(p[:, 2]) - size[1]], axis=1)
        return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(axis=1), 0)
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        q = np.abs(p) - size[:3]
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    if gtype == mujoco.mjtGeom.mjGEOM_ELLIPSOID:  # first-order approximation, exact on the axes
        k0 = np.linalg.norm(p / size[:3], axis=1)
        k1 = np.linalg.norm(p / size[:3] ** 2, axis=1)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)
    raise NotImplementedError(f"geom type {gtype} has no analytic SDF; use primitives for manipulated objects")
