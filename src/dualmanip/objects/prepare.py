"""From a mesh file to a prepared object: rest pose, size checks, convex parts for contact, inertia, looks.

Any file trimesh reads (OBJ, PLY, STL, GLB, …) in the file's units times ``scale``. The mesh is turned so
its ``up`` axis points along +z, then moved so it stands on z = 0 with its bounding box centred in x and y:
that is the object's rest frame, the frame of its template, its material coordinates and its grasp region.
Contact uses a convex decomposition (CoACD) or the single convex hull; the inertia is that of the parts
at a uniform density giving ``mass_kg``.
"""

from __future__ import annotations

import hashlib
import io
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dualmanip.errors import ConfigError
from dualmanip.objects.store import ObjectSpec, check_name, objects_dir, remove_object

if TYPE_CHECKING:
    import trimesh

UPS = ("x", "y", "z", "-x", "-y", "-z", "stable")
COLLISIONS = ("coacd", "hull")
MIN_SIZE_M, MAX_SIZE_M = 0.015, 0.30
MAX_GRIP_M = 0.125  # the 2F-140 opens 140 mm: the object's narrower horizontal side must fit with room


@dataclass(frozen=True)
class PrepareOptions:
    scale: float = 1.0
    up: str = "z"
    mass_kg: float = 0.1
    friction: float = 1.0
    collision: str = "coacd"
    coacd_threshold: float = 0.08  # CoACD's concavity threshold: lower = more, tighter parts
    max_hulls: int = 12
    grasp_region: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    description: str = ""


def load_mesh(path: Path) -> trimesh.Trimesh:
    import trimesh

    if not path.is_file():
        raise ConfigError(f"mesh file {path} does not exist")
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many types for corrupt or unknown files
        raise ConfigError(f"could not read mesh {path}: {type(exc).__name__}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ConfigError(f"{path} holds no triangles")
    if not np.all(np.isfinite(mesh.vertices)):
        raise ConfigError(f"{path} has non-finite vertices")
    return mesh


def _up_rotation(mesh: trimesh.Trimesh, up: str) -> np.ndarray:
    """4x4 rotation taking the named axis to +z ("stable": trimesh's most probable resting pose)."""
    import trimesh

    if up == "stable":
        poses, _ = trimesh.poses.compute_stable_poses(mesh)
        T = np.array(poses[0], float)
        T[:3, 3] = 0.0
        return T
    sign = -1.0 if up.startswith("-") else 1.0
    axis = np.eye(3)["xyz".index(up[-1])] * sign
    R = trimesh.geometry.align_vectors(axis, [0.0, 0.0, 1.0])
    return np.asarray(R, float)


def rest_mesh(mesh: trimesh.Trimesh, opts: PrepareOptions) -> trimesh.Trimesh:
    """The mesh in the rest frame (a copy), after the size checks."""
    if opts.up not in UPS:
        raise ConfigError(f"--up {opts.up!r}: choose one of {', '.join(UPS)}")
    if not opts.scale > 0:
        raise ConfigError(f"--scale must be positive, got {opts.scale}")
    m = mesh.copy()
    m.apply_scale(opts.scale)
    m.apply_transform(_up_rotation(m, opts.up))
    lo, hi = m.bounds
    m.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    ext = m.extents
    if ext.max() > MAX_SIZE_M or ext.max() < MIN_SIZE_M:
        hint = f" (e.g. --scale {opts.scale * 0.12 / ext.max():.3g} makes it 12 cm)"
        raise ConfigError(
            f"the object is {100 * ext.max():.1f} cm across at --scale {opts.scale:g}; it must be "
            f"{100 * MIN_SIZE_M:.1f}-{100 * MAX_SIZE_M:.0f} cm{hint}"
        )
    if min(ext[0], ext[1]) > MAX_GRIP_M:
        raise ConfigError(
            f"the object is {100 * ext[0]:.1f} x {100 * ext[1]:.1f} cm in plan: too wide for the 2F-140's "
            f"{100 * MAX_GRIP_M:.1f} cm grip either way"
        )
    return m


def convex_parts(m: trimesh.Trimesh, opts: PrepareOptions) -> list[trimesh.Trimesh]:
    """Convex pieces for contact: CoACD's decomposition (each piece's hull), or the one convex hull."""
    import trimesh

    if opts.collision not in COLLISIONS:
        raise ConfigError(f"--collision {opts.collision!r}: choose one of {', '.join(COLLISIONS)}")
    if opts.collision == "hull":
        return [m.convex_hull]
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(m.vertices), np.asarray(m.faces)),
        threshold=opts.coacd_threshold,
        max_convex_hull=opts.max_hulls,
        decimate=True,
        max_ch_vertex=64,  # MuJoCo's convex collision is fastest on small hulls
        seed=0,
    )
    hulls = [trimesh.Trimesh(v, f).convex_hull for v, f in parts]
    hulls = [h for h in hulls if h.volume > 1e-9]
    return hulls or [m.convex_hull]


SELF_MATCH_WARN_M = 0.002


def self_match_m(m: trimesh.Trimesh) -> tuple[float, float, float]:
    """How closely the object matches itself turned half a turn about each rest axis through its centre:
    the median distance (m) from the turned surface to the surface. Below a few millimetres no depth-only
    check can tell its ends apart (a correspondence matched end for end fits as well as the right one)."""
    import trimesh
    from pykdtree.kdtree import KDTree

    pts = np.asarray(trimesh.sample.sample_surface(m, 4000, seed=0)[0])
    q = pts - pts.mean(axis=0)
    tree = KDTree(np.ascontiguousarray(q))
    out = []
    for ax in range(3):
        flip = -np.ones(3)
        flip[ax] = 1.0
        d, _ = tree.query(np.ascontiguousarray(q * flip), k=1)
        out.append(float(np.median(d)))
    return (out[0], out[1], out[2])


def inertia_of(hulls: list[trimesh.Trimesh], mass_kg: float) -> tuple[float, ...]:
    """Centre of mass (3) and the inertia at it (ixx iyy izz ixy ixz iyz) of the parts at one density."""
    import trimesh

    whole: Any = trimesh.util.concatenate(hulls)
    whole.density = mass_kg / max(float(sum(h.volume for h in hulls)), 1e-12)
    com = np.asarray(whole.center_mass)
    inertia = np.asarray(whole.moment_inertia)
    return (*com.tolist(), inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2])


def _looks(m: trimesh.Trimesh) -> tuple[tuple[float, float, float, float], bytes | None]:
    """The material colour, and the texture image as PNG bytes when the mesh has one with UVs."""
    vis: Any = m.visual  # ColorVisuals | TextureVisuals
    rgba = (0.8, 0.8, 0.8, 1.0)
    if vis.kind == "vertex":
        c = np.asarray(vis.vertex_colors, float).mean(axis=0) / 255.0  # MuJoCo has no vertex colours
        return (float(c[0]), float(c[1]), float(c[2]), 1.0), None
    if vis.kind == "face":
        c = np.asarray(vis.face_colors, float).mean(axis=0) / 255.0
        return (float(c[0]), float(c[1]), float(c[2]), 1.0), None
    if vis.kind == "texture":
        mat = vis.material
        image = getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None)
        if image is not None and getattr(vis, "uv", None) is not None:
            buf = io.BytesIO()
            image.convert("RGB").save(buf, format="PNG")
            return (1.0, 1.0, 1.0, 1.0), buf.getvalue()
        color = getattr(mat, "main_color", None)
        if color is not None:
            c = np.asarray(color, float) / 255.0
            rgba = (float(c[0]), float(c[1]), float(c[2]), 1.0)
    return rgba, None


def _obj_text(m: trimesh.Trimesh, with_uv: bool) -> str:
    """Wavefront OBJ of the rest mesh (positions, UVs when textured; no material file: MuJoCo ignores it)."""
    lines = [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in m.vertices]
    if with_uv:
        visual: Any = m.visual
        lines += [f"vt {u:.6g} {v:.6g}" for u, v in np.asarray(visual.uv)]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in np.asarray(m.faces) + 1]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in np.asarray(m.faces) + 1]
    return "\n".join(lines) + "\n"


def add_object(
    mesh_path: Path, name: str, opts: PrepareOptions = PrepareOptions(), *, force: bool = False
) -> ObjectSpec:
    """Prepare ``mesh_path`` and keep it as ``name`` in the user directory (``force``: replace one there)."""
    check_name(name)
    folder = objects_dir() / name
    if folder.exists() and not force:
        raise ConfigError(f"an object named {name!r} exists ({folder}); pass --force to replace it")
    mesh = load_mesh(mesh_path)
    m = rest_mesh(mesh, opts)
    hulls = convex_parts(m, opts)
    rgba, png = _looks(m)
    digest = hashlib.sha256(mesh_path.read_bytes() + repr(opts).encode()).hexdigest()
    spec = ObjectSpec(
        name=name,
        source=str(mesh_path.resolve()),
        sha256=digest,
        scale=opts.scale,
        up=opts.up,
        mass_kg=opts.mass_kg,
        friction=opts.friction,
        extents_m=tuple(float(x) for x in m.extents),  # type: ignore[arg-type]
        hulls=len(hulls),
        collision=opts.collision,
        rgba=rgba,
        textured=png is not None,
        grasp_region=opts.grasp_region,
        description=opts.description or f"a {name.replace('_', ' ')}",
        inertia=inertia_of(hulls, opts.mass_kg),
        self_match_m=self_match_m(m),
    )
    tmp = folder.with_name(f".{name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    (tmp / "visual.obj").write_text(_obj_text(m, png is not None))
    if png is not None:
        (tmp / "texture.png").write_bytes(png)
    for k, h in enumerate(hulls):
        h.export(tmp / f"hull_{k:03d}.stl")
    (tmp / "object.json").write_text(spec.to_json())
    if folder.exists():
        remove_object(name)  # its old checkpoint and data describe the old mesh
    tmp.replace(folder)
    return spec
