"""Ground-truth material coordinates: where on the object's *rest shape* an observed point lies.

For a pixel whose segmentation says geom ``g`` of body ``b``, the world point ``p`` is taken into ``b``'s
frame (which moves rigidly with that piece) and then into the object's rest configuration:
``X_rest = T_root_b(rest) @ T_b_world(now) @ p``. For rigid objects, articulated toys and chains of
capsules this is exact: every piece is rigid. The rest configuration is the object's compiled default
(all joints at zero), expressed in the root body's frame.

Also here: the rest-shape surface (per-geom analytic signed distance — approximate for mesh geoms — and
area-weighted sampling that drops points buried inside neighbouring geoms) — for templates, training labels and scoring. These are
simulator truth: the referee's and the trainer's, never a method's input.
"""

from __future__ import annotations

import mujoco
import numpy as np

from dualmanip.geometric.template import Template, finish_template
from dualmanip.geometry import geom_sdf, invert_T, make_T, swing_of, transform_points
from dualmanip.scene import ObjectEntry
from dualmanip.types import FloatArray

_G = mujoco.mjtGeom


def _T_world_body(data: mujoco.MjData, b: int) -> FloatArray:
    return make_T(data.xmat[b].reshape(3, 3).copy(), data.xpos[b].copy())


def _T_world_geom(data: mujoco.MjData, g: int) -> FloatArray:
    return make_T(data.geom_xmat[g].reshape(3, 3).copy(), data.geom_xpos[g].copy())


class _MeshSurface:
    """A mesh geom's triangles in its own frame (MuJoCo's compiled vertices), for sampling and distances.

    The signed distance is approximate: to the nearest of a dense surface sample (about 1 mm apart on a
    10 cm object), signed by that sample's face normal. It decides only which samples lie buried inside
    another geom; the template's normals are the faces' own.
    """

    def __init__(self, model: mujoco.MjModel, g: int) -> None:
        import trimesh
        from pykdtree.kdtree import KDTree

        m = int(model.geom_dataid[g])
        va, vn = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, fn = model.mesh_faceadr[m], model.mesh_facenum[m]
        self.mesh = trimesh.Trimesh(
            model.mesh_vert[va : va + vn].copy(), model.mesh_face[fa : fa + fn].copy(), process=False
        )
        pts, faces = trimesh.sample.sample_surface(self.mesh, 20_000, seed=0)
        self._pts, self._normals = np.asarray(pts), np.asarray(self.mesh.face_normals[faces])
        self._tree = KDTree(self._pts)

    def sample(self, n: int, rng: np.random.Generator) -> tuple[FloatArray, float, FloatArray]:
        import trimesh

        pts, faces = trimesh.sample.sample_surface(self.mesh, n, seed=int(rng.integers(2**31)))
        return np.asarray(pts), float(self.mesh.area), np.asarray(self.mesh.face_normals[faces])

    def sdf(self, p: FloatArray) -> FloatArray:
        d, i = self._tree.query(np.ascontiguousarray(p, float), k=1)
        sign = np.sign(((p - self._pts[i]) * self._normals[i]).sum(axis=1))
        return np.asarray(np.where(sign == 0, 1.0, sign) * d)


def _sample_geom_surface(gtype: int, size: FloatArray, n: int, rng: np.random.Generator) -> tuple[FloatArray, float]:
    """(n, 3) roughly uniform surface samples in the geom frame and the surface area (m^2)."""
    import trimesh

    if gtype == _G.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=4, radius=size[0])
    elif gtype == _G.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[48, 48])
    elif gtype == _G.mjGEOM_CYLINDER:
        mesh = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=64)
    elif gtype == _G.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2 * size[:3])
    elif gtype == _G.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
        mesh.apply_scale(size[:3])
    else:
        raise NotImplementedError(f"geom type {gtype} cannot be sampled")
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
    # Project onto the exact primitive (the tessellation is a few 0.1 mm inside curved surfaces).
    if gtype in (_G.mjGEOM_SPHERE, _G.mjGEOM_CAPSULE, _G.mjGEOM_CYLINDER):
        pts = _project(gtype, size, np.asarray(pts))
    return np.asarray(pts), float(mesh.area)


def _project(gtype: int, size: FloatArray, p: FloatArray) -> FloatArray:
    eps = 1e-6
    for _ in range(3):  # SDF gradient steps (exact for sphere and capsule)
        d = geom_sdf(gtype, size, p)
        g = np.stack([(geom_sdf(gtype, size, p + eps * e) - d) / eps for e in np.eye(3)], axis=1)
        g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
        p = p - d[:, None] * g
    return p


class MaterialMap:
    """Maps observed object points to rest-shape coordinates (object root frame) and back."""

    def __init__(self, model: mujoco.MjModel, obj: ObjectEntry) -> None:
        self.model, self.obj = model, obj
        self.body_ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in obj.bodies])
        self.root_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, obj.root_body)
        self.geom_ids = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in set(self.body_ids)])
        rest = mujoco.MjData(model)  # qpos0: every joint of the object at its default
        mujoco.mj_kinematics(model, rest)
        T_root_world = invert_T(_T_world_body(rest, self.root_id))
        self.T_root_body_rest = {int(b): T_root_world @ _T_world_body(rest, b) for b in self.body_ids}
        self.T_root_geom_rest = {int(g): T_root_world @ _T_world_geom(rest, g) for g in self.geom_ids}
        self._lut = np.full(model.ngeom, False)
        self._lut[self.geom_ids] = True
        # The surface the cameras see: geom groups 0-2 (a mesh object's contact hulls are group 3).
        self.surface_geoms = np.array([g for g in self.geom_ids if model.geom_group[g] <= 2], int)
        self._meshes: dict[int, _MeshSurface] = {}  # built on first use: most maps only carry points

    def _mesh(self, g: int) -> _MeshSurface | None:
        if self.model.geom_type[g] != _G.mjGEOM_MESH:
            return None
        if g not in self._meshes:
            self._meshes[g] = _MeshSurface(self.model, g)
        return self._meshes[g]

    def _geom_sdf(self, g: int, local: FloatArray) -> FloatArray:
        mesh = self._mesh(g)
        if mesh is not None:
            return mesh.sdf(local)
        return geom_sdf(int(self.model.geom_type[g]), self.model.geom_size[g], local)

    def _sample_geom(self, g: int, n: int, rng: np.random.Generator) -> tuple[FloatArray, float, FloatArray]:
        """Samples on geom ``g`` (its frame), its area, and the samples' normals (NaN: take the SDF's)."""
        mesh = self._mesh(g)
        if mesh is not None:
            return mesh.sample(n, rng)
        p, a = _sample_geom_surface(int(self.model.geom_type[g]), self.model.geom_size[g], n, rng)
        return p, a, np.full_like(p, np.nan)

    def is_object(self, geom_ids: np.ndarray) -> np.ndarray:
        """Boolean mask of pixels/points that belong to this object (geom id -1 = background)."""
        g = np.asarray(geom_ids)
        return (g >= 0) & self._lut[np.clip(g, 0, None)]

    def material_coords(self, data: mujoco.MjData, points_world_m: FloatArray, geom_ids: np.ndarray) -> FloatArray:
        """(N, 3) rest-shape coordinates of points on this object; NaN rows for points not on it."""
        out = np.full((len(points_world_m), 3), np.nan)
        on = self.is_object(geom_ids)
        bodies = self.model.geom_bodyid[np.asarray(geom_ids)[on]]
        pts = points_world_m[on]
        res = np.empty_like(pts)
        for b in np.unique(bodies):
            sel = bodies == b
            T = self.T_root_body_rest[int(b)] @ invert_T(_T_world_body(data, int(b)))
            res[sel] = transform_points(T, pts[sel])
        out[on] = res
        return out

    def rest_to_world(self, data: mujoco.MjData, points_rest: FloatArray, geom_of_point: np.ndarray) -> FloatArray:
        """Inverse map: rest-shape points (each tagged with its geom) to where they are now."""
        out = np.empty_like(points_rest)
        bodies = self.model.geom_bodyid[geom_of_point]
        for b in np.unique(bodies):
            sel = bodies == b
            T = _T_world_body(data, int(b)) @ invert_T(self.T_root_body_rest[int(b)])
            out[sel] = transform_points(T, points_rest[sel])
        return out

    def geom_rotations(self, data: mujoco.MjData, geom_ids: np.ndarray) -> FloatArray:
        """(K, 3, 3) world rotations of the geoms ``geom_ids`` now: the reference :meth:`untwist` needs."""
        return np.stack([_T_world_geom(data, int(g))[:3, :3] for g in geom_ids])

    def untwist(
        self, data: mujoco.MjData, points_world_m: FloatArray, geom_ids: np.ndarray, R_world_geom_ref: FloatArray
    ) -> FloatArray:
        """Where points of material (K, 3), on geoms ``geom_ids`` (K,), would be now had each axisymmetric
        geom (a capsule or cylinder of a body in ``obj.axisymmetric_bodies``) not spun about its own axis
        since the reference rotations ``R_world_geom_ref`` (K, 3, 3) (:meth:`geom_rotations`). The spin moves
        the material, not the surface: no depth-only method can see it. Other points are returned as they are.
        """
        sym = {mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, b) for b in self.obj.axisymmetric_bodies}
        out = np.array(points_world_m, dtype=float)
        for k, g in enumerate(np.asarray(geom_ids, int)):
            if int(self.model.geom_bodyid[g]) not in sym or int(self.model.geom_type[g]) not in (
                _G.mjGEOM_CAPSULE,
                _G.mjGEOM_CYLINDER,
            ):
                continue
            T_now = _T_world_geom(data, int(g))
            local = T_now[:3, :3].T @ (out[k] - T_now[:3, 3])
            R_ref = R_world_geom_ref[k]
            R = R_ref @ swing_of(R_ref.T @ T_now[:3, :3], np.array([0.0, 0.0, 1.0]))  # the geom's axis is its z
            out[k] = T_now[:3, 3] + R @ local
        return out

    def rest_sdf(self, points_rest: FloatArray) -> FloatArray:
        """Signed distance (m) of rest-frame points to the rest shape (union of the object's geoms)."""
        d = np.full(len(points_rest), np.inf)
        for g in self.surface_geoms:
            local = transform_points(invert_T(self.T_root_geom_rest[int(g)]), points_rest)
            d = np.minimum(d, self._geom_sdf(int(g), local))
        return d

    def sample_rest_surface(
        self, n: int, rng: np.random.Generator, *, oversample: int = 8
    ) -> tuple[FloatArray, np.ndarray]:
        """``n`` points on the rest-shape's outer surface (area-weighted; points buried inside other geoms
        dropped), with the geom each lies on. Farthest-point thinning is the template builder's job."""
        pts, geoms, _ = self._sample_rest(n, rng, oversample)
        return pts, geoms

    def _sample_rest(
        self, n: int, rng: np.random.Generator, oversample: int
    ) -> tuple[FloatArray, np.ndarray, FloatArray]:
        pts_all, geoms_all, normals_all = [], [], []
        areas = {}
        samples = {}
        for g in self.surface_geoms:
            _, a, _ = self._sample_geom(int(g), 64, rng)
            areas[int(g)] = a
        total = sum(areas.values())
        for g, a in areas.items():
            k = max(8, int(np.ceil(oversample * n * a / total)))
            p, _, nrm = self._sample_geom(g, k, rng)
            R = self.T_root_geom_rest[g][:3, :3]
            samples[g] = (transform_points(self.T_root_geom_rest[g], p), nrm @ R.T)
        for g, (p, nrm) in samples.items():
            others = [h for h in samples if h != g]
            buried = np.zeros(len(p), bool)
            for h in others:
                local = transform_points(invert_T(self.T_root_geom_rest[h]), p)
                buried |= self._geom_sdf(h, local) < -5e-4
            pts_all.append(p[~buried])
            normals_all.append(nrm[~buried])
            geoms_all.append(np.full((~buried).sum(), g))
        pts, geoms, normals = np.concatenate(pts_all), np.concatenate(geoms_all), np.concatenate(normals_all)
        idx = rng.choice(len(pts), size=min(n, len(pts)), replace=False)
        return pts[idx], geoms[idx], normals[idx]


def template_from_material(material: MaterialMap, n: int = 1024, *, seed: int = 0) -> Template:
    """The object's template from its own geometry at rest: ``n`` farthest-point surface samples with their
    outward normals (the SDF's gradient) and geoms."""
    rng = np.random.default_rng(seed)
    pts, geoms, normals = material._sample_rest(20 * n, rng, 8)
    todo = np.isnan(normals[:, 0])  # primitives: the SDF's gradient; meshes carry their faces' normals
    if todo.any():
        eps, q = 1e-4, pts[todo]
        d0 = material.rest_sdf(q)
        grad = np.stack([(material.rest_sdf(q + eps * e) - d0) / eps for e in np.eye(3)], axis=1)
        normals[todo] = grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)
    return finish_template(material.obj.name, pts, normals, geoms, n)
