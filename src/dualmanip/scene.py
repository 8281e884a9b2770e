"""What a method may know about the scene: the objects' names, kinds and named parts (the catalogue).

A planner grounds an instruction against these names; the segmenter turns a name or a part's description
into masks. The body names are how the simulator's segmenter (and a task's referee) find an object; a
method uses them only through the segmenter. Nothing here is simulator state: poses, contacts and
material coordinates stay on the simulator's side (:class:`~dualmanip.sim.tasks.base.TaskState`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

from dualmanip.errors import InvalidInputError, UnknownNameError


@dataclass(frozen=True)
class Region:
    """A named part of an object, for interaction grounding: some of its bodies, optionally cut by a box.

    ``local_box`` = (centre (3,), half extents (3,)) in the frame of ``bodies[0]``; points of that body
    outside the box are not in the region.
    """

    name: str
    description: str
    bodies: tuple[str, ...]
    local_box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None


@dataclass(frozen=True, kw_only=True)
class ObjectEntry:
    """A catalogue entry: names the planner may use, the MuJoCo bodies that make the object, its parts."""

    name: str
    aliases: tuple[str, ...]
    bodies: tuple[str, ...]
    root_body: str
    kind: Literal["rigid", "articulated", "deformable", "fixture"]
    manipulable: bool
    regions: tuple[Region, ...] = ()
    description: str = ""
    # Bodies whose only geometry is a capsule or cylinder: their spin about its own axis moves the material
    # but not the surface, so a depth camera cannot see it (the snake's segments on ball joints). Scoring
    # reports a twist-free error beside the strict one for contacts on them (see MaterialMap.untwist).
    axisymmetric_bodies: tuple[str, ...] = ()

    def region(self, name: str) -> Region:
        for r in self.regions:
            if r.name == name:
                return r
        raise UnknownNameError(f"region of {self.name}", name, [r.name for r in self.regions])


@dataclass(frozen=True)
class Catalogue:
    objects: tuple[ObjectEntry, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def get(self, name: str) -> ObjectEntry:
        key = name.strip().lower()
        for o in self.objects:
            if key == o.name or key in o.aliases:
                return o
        known = [o.name for o in self.objects] + [a for o in self.objects for a in o.aliases]
        raise UnknownNameError("object", name, known)

    def to_dict(self) -> dict[str, object]:
        """Plain data (JSON-able): what a recorded bag stores of its scene."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: object) -> Catalogue:
        """The inverse of :meth:`to_dict`; a malformed description is an InvalidInputError."""

        def tup(x: object) -> object:
            return tuple(tup(v) for v in x) if isinstance(x, list | tuple) else x

        try:
            objs = []
            for o in data["objects"]:  # type: ignore[index]
                regions = tuple(
                    Region(r["name"], r["description"], tuple(r["bodies"]), tup(r.get("local_box")))  # type: ignore[arg-type]
                    for r in o.get("regions", ())
                )
                fields: dict[str, Any] = {
                    k: (tup(v) if isinstance(v, list) else v) for k, v in o.items() if k != "regions"
                }
                objs.append(ObjectEntry(**fields, regions=regions))
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInputError(f"not a scene catalogue ({type(exc).__name__}: {exc})") from None
        return cls(tuple(objs))
