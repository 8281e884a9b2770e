"""The user directory and the objects kept in it.

Layout (``DUALMANIP_HOME``, default ``~/.dualmanip``)::

    objects/<name>/object.json     the ObjectSpec (below)
    objects/<name>/visual.obj      the rest-posed visual mesh (metres, z up, bottom at z = 0)
    objects/<name>/texture.png     its texture, when the mesh had one
    objects/<name>/hull_<k>.stl    convex parts for contact
    checkpoints/<name>.pt          its correspondence network (`dualmanip train --object <name>`)
    data/<name>/<digest>/          its rendered training data (a changed mesh gets a new digest)

Nothing here is inside the installed package: a user's objects survive upgrades, and training never
overwrites a shipped checkpoint.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

from dualmanip.errors import ConfigError, UnknownNameError

SPEC_FORMAT = "dualmanip-object-v1"
NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,31}$")


def home() -> Path:
    """The user directory: ``$DUALMANIP_HOME``, else ``~/.dualmanip``."""
    env = os.environ.get("DUALMANIP_HOME")
    return Path(env).expanduser() if env else Path.home() / ".dualmanip"


def objects_dir() -> Path:
    return home() / "objects"


@dataclass(frozen=True)
class ObjectSpec:
    """A prepared user object. Lengths in metres, in the object's rest frame (z up, bottom at z = 0,
    the bounding box centred in x and y)."""

    name: str
    source: str  # the mesh file it was made from
    sha256: str  # of that file's bytes and the preparation options
    scale: float
    up: str
    mass_kg: float
    friction: float
    extents_m: tuple[float, float, float]
    hulls: int
    collision: str  # "coacd" | "hull"
    rgba: tuple[float, float, float, float]
    textured: bool
    # Centre and half extents of the part to grasp by (rest frame); None: anywhere on the object.
    grasp_region: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    description: str = ""
    aliases: tuple[str, ...] = field(default_factory=tuple)
    inertia: tuple[float, ...] = ()  # com (3) and full inertia (ixx iyy izz ixy ixz iyz) at the com, kg m^2
    # Median distance (m) of the surface turned half a turn about the rest x, y, z axes to itself (prepare.py)
    self_match_m: tuple[float, ...] = ()

    @property
    def folder(self) -> Path:
        return objects_dir() / self.name

    @property
    def display(self) -> str:
        """The catalogue name: underscores read as spaces ("rubber_duck" → "rubber duck")."""
        return self.name.replace("_", " ")

    @property
    def digest(self) -> str:
        return self.sha256[:10]

    def to_json(self) -> str:
        return json.dumps({"format": SPEC_FORMAT, **asdict(self)}, indent=2)

    @classmethod
    def from_json(cls, text: str, where: Path) -> ObjectSpec:
        try:
            d = json.loads(text)
            if d.pop("format", None) != SPEC_FORMAT:
                raise ValueError(f"not a {SPEC_FORMAT} file")
            d["extents_m"] = tuple(d["extents_m"])
            d["rgba"] = tuple(d["rgba"])
            d["aliases"] = tuple(d.get("aliases", ()))
            d["inertia"] = tuple(d.get("inertia", ()))
            d["self_match_m"] = tuple(d.get("self_match_m", ()))
            if d.get("grasp_region") is not None:
                d["grasp_region"] = (tuple(d["grasp_region"][0]), tuple(d["grasp_region"][1]))
            return cls(**d)
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"{where} is not a readable object description ({exc}); re-add the object") from None


def check_name(name: str) -> str:
    if not NAME_RE.match(name):
        raise ConfigError(
            f"object name {name!r}: use 1-32 lower-case letters, digits and underscores, starting with a letter"
        )
    return name


def list_objects() -> list[ObjectSpec]:
    """Every object in the user directory (a folder without a readable object.json is skipped)."""
    root = objects_dir()
    if not root.is_dir():
        return []
    out = []
    for d in sorted(root.iterdir()):
        f = d / "object.json"
        if f.is_file():
            try:
                out.append(ObjectSpec.from_json(f.read_text(), f))
            except ConfigError:
                continue
    return out


def load_object(name: str) -> ObjectSpec:
    f = objects_dir() / name / "object.json"
    if not f.is_file():
        raise UnknownNameError("user object", name, [o.name for o in list_objects()])
    return ObjectSpec.from_json(f.read_text(), f)


def user_object(display_name: str) -> ObjectSpec | None:
    """The stored object a catalogue name ("rubber duck") belongs to, if any."""
    return next((o for o in list_objects() if o.display == display_name), None)


def is_user_object(display_name: str) -> bool:
    return user_object(display_name) is not None


def checkpoint_path(name: str) -> Path:
    return home() / "checkpoints" / f"{name.replace(' ', '_')}.pt"


def data_root(spec: ObjectSpec | None = None) -> Path:
    """The rendered-data cache: one folder per object and mesh digest (built-ins: ``outputs/data``)."""
    return home() / "data" / spec.name / spec.digest if spec else Path("outputs/data")


def remove_object(name: str) -> list[Path]:
    """Delete an object, its checkpoint and its rendered data; returns what was removed."""
    spec = load_object(name)
    gone = [spec.folder]
    shutil.rmtree(spec.folder)
    if checkpoint_path(name).exists():
        checkpoint_path(name).unlink()
        gone.append(checkpoint_path(name))
    data = home() / "data" / name
    if data.exists():
        shutil.rmtree(data)
        gone.append(data)
    return gone
