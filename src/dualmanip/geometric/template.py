"""Templates: the persistent reference cloud ``P_ref`` (M = 1024 points) of a manipulated object.

Built once per object, before any trial (the paper scans the object with Hunyuan3D; here the embedded
default samples the object's own MJCF geometry in its rest configuration, and :func:`template_from_mesh`
takes any mesh file a user has). Points are spread by farthest-point sampling (``fpsample``) over a dense
area-weighted surface sample, and kept with their normals. ``center_m`` and ``scale_m`` define the
normalised frame the network works in (template centred, unit RMS radius).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dualmanip.errors import InvalidInputError
from dualmanip.types import FloatArray


@dataclass(frozen=True)
class Template:
    name: str
    points_m: FloatArray  # (M, 3) rest-shape points in the object's root frame
    normals: FloatArray  # (M, 3) outward unit normals
    geom_ids: np.ndarray  # (M,) MuJoCo geom each point lies on (-1 for mesh templates)
    center_m: FloatArray  # (3,)
    scale_m: float

    @property
    def normalized(self) -> FloatArray:
        return (self.points_m - self.center_m) / self.scale_m

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "points_m": self.points_m,
            "normals": self.normals,
            "geom_ids": self.geom_ids,
            "center_m": self.center_m,
            "scale_m": np.array(self.scale_m),
        }

    @classmethod
    def from_arrays(cls, name: str, a: dict[str, np.ndarray]) -> Template:
        return cls(name, a["points_m"], a["normals"], a["geom_ids"], a["center_m"], float(a["scale_m"]))


def farthest_point_indices(points: FloatArray, n: int, *, start: int = 0) -> np.ndarray:
    """Indices of ``n`` farthest-point samples (fpsample's KD-tree implementation)."""
    import fpsample

    if len(points) < n:
        raise InvalidInputError(f"need at least {n} points for farthest-point sampling, got {len(points)}")
    h = int(min(5, max(1, np.floor(np.log2(max(len(points), 2))))))  # the KD-line height needs 2**h <= points
    return np.asarray(
        fpsample.bucket_fps_kdline_sampling(np.ascontiguousarray(points, np.float32), n, h=h, start_idx=start)
    )


def finish_template(name: str, pts: FloatArray, normals: FloatArray, geoms: np.ndarray, n: int) -> Template:
    idx = farthest_point_indices(pts, n)
    pts, normals, geoms = pts[idx], normals[idx], geoms[idx]
    center = pts.mean(axis=0)
    scale = float(np.sqrt(((pts - center) ** 2).sum(axis=1).mean()))
    return Template(name, pts, normals, geoms, center, scale)


def template_from_mesh(path: Path, n: int = 1024, *, name: str | None = None, scale: float = 1.0) -> Template:
    """From any mesh file trimesh reads (OBJ, PLY, STL, GLB …), in the file's units times ``scale``."""
    import trimesh

    from dualmanip.objects.prepare import load_mesh

    mesh = load_mesh(path)  # a missing, corrupt or empty file is a ConfigError that says which
    mesh.apply_scale(scale)
    pts, faces = trimesh.sample.sample_surface(mesh, 20 * n, seed=0)
    normals = mesh.face_normals[faces]
    return finish_template(name or path.stem, np.asarray(pts), np.asarray(normals), np.full(len(pts), -1), n)


def normalizer(template: Template) -> FloatArray:
    """T_template_norm: normalised template coordinates → template (object root) frame, metres."""
    T = np.eye(4)
    T[:3, :3] *= template.scale_m
    T[:3, 3] = template.center_m
    return T
