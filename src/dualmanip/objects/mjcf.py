"""A prepared user object as MJCF: one free body, a visual mesh the cameras see, convex parts for contact.

The visual mesh is in geom group 1 and collides with nothing; the convex parts are in group 3 (hidden
from the cameras and the segmenter) and carry the contact. The body's inertia is the prepared one. The
files travel in memory (:attr:`SceneExtras.files`), named after the object so two objects never clash.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

from dualmanip.objects.store import ObjectSpec
from dualmanip.sim.tasks.common import pos_attr, quat_attr
from dualmanip.types import FloatArray

VISUAL_GROUP, COLLISION_GROUP = 1, 3


@dataclass(frozen=True)
class ObjectXml:
    assets: str
    body: str
    files: tuple[tuple[str, bytes], ...]


def body_name(spec: ObjectSpec) -> str:
    return f"obj_{spec.name}"


@lru_cache(maxsize=16)
def _files(spec: ObjectSpec) -> tuple[tuple[str, bytes], ...]:
    """The object's mesh and texture files under their MJCF names, read once per prepared mesh (a scene is
    built at every reset; ``spec`` carries the mesh's digest, so a re-added object is read afresh)."""
    names = [
        "visual.obj",
        *(["texture.png"] if spec.textured else []),
        *(f"hull_{k:03d}.stl" for k in range(spec.hulls)),
    ]
    return tuple((f"{spec.name}_{f}", (spec.folder / f).read_bytes()) for f in names)


def object_xml(spec: ObjectSpec, T_world: FloatArray) -> ObjectXml:
    n, b = spec.name, body_name(spec)
    assets = [f'<mesh name="{n}_visual" file="{n}_visual.obj" inertia="shell"/>']
    if spec.textured:
        assets.append(f'<texture name="{n}_tex" type="2d" file="{n}_texture.png"/>')
        assets.append(f'<material name="{n}_mat" texture="{n}_tex"/>')
    else:
        assets.append(f'<material name="{n}_mat" rgba="{" ".join(f"{c:.4g}" for c in spec.rgba)}"/>')
    hull_geoms = []
    for k in range(spec.hulls):
        assets.append(f'<mesh name="{n}_hull{k}" file="{n}_hull_{k:03d}.stl"/>')
        hull_geoms.append(
            f'<geom name="{b}_hull{k}" type="mesh" mesh="{n}_hull{k}" group="{COLLISION_GROUP}" '
            f'friction="{spec.friction:g} 0.01 0.001" rgba="0.5 0.5 0.5 0"/>'
        )
    com, I = spec.inertia[:3], spec.inertia[3:]
    inertial = (
        f'<inertial pos="{" ".join(f"{c:.6g}" for c in com)}" mass="{spec.mass_kg:g}" '
        f'fullinertia="{" ".join(f"{max(i, 1e-9) if j < 3 else i:.6g}" for j, i in enumerate(I))}"/>'
    )
    body = f"""
    <body name="{b}" pos="{pos_attr(T_world)}" quat="{quat_attr(T_world)}">
      <freejoint name="{b}_free"/>
      {inertial}
      <geom name="{b}_visual" type="mesh" mesh="{n}_visual" material="{n}_mat" group="{VISUAL_GROUP}"
            contype="0" conaffinity="0"/>
      {"".join(hull_geoms)}
    </body>"""
    return ObjectXml("".join(assets), body, _files(spec))
