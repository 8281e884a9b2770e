"""Every setting of an experiment, reachable from the command line: an experiment is a command.

:class:`RunConfig` gathers the typed configs of one episode — the simulated cell (``env``), the shared
interaction module (``interaction``), the models behind the shared interfaces (``backends``: ``--planner``,
``--segmenter``, ``--grasps`` and ``--vlm-*`` set them too) and each method's own (``dualmanip``, ``rekep``, ``omnimanip``,
``clea``). Any field can be overridden on ``run``, ``bench``, ``demo`` and ``latency --methods`` with
``--PATH VALUE`` (``--dualmanip.tracker.readout.name rigid``, ``--interaction.failures-to-replan 6``,
``--env.rates.camera-hz 15``; ``_`` and ``-`` are the same) or from a YAML/JSON file (``--config FILE``,
nested mappings of the fields to change; the command line wins). ``corr-eval`` and ``latency --object``
take the geometric path's :class:`~dualmanip.geometric.tracker.TrackerConfig` the same way (``--tracker.…``).
Parsing is `tyro <https://brentyi.github.io/tyro/>`_'s; a bad path or value is a one-line
:class:`~dualmanip.errors.ConfigError`. ``dualmanip config`` prints the resolved configuration.

Every stored episode records its resolved configuration and its :func:`digest`; a store made under
one configuration refuses rows of another unless asked (``bench --mix-configs``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from dualmanip.backends import Backends
from dualmanip.errors import ConfigError
from dualmanip.geometric.tracker import TrackerConfig
from dualmanip.methods.clea import CLEAConfig
from dualmanip.methods.dualmanip import DualManipConfig
from dualmanip.methods.omnimanip import OmniManipConfig
from dualmanip.methods.rekep import ReKepConfig
from dualmanip.methods.rules import InteractionConfig
from dualmanip.sim.env import EnvConfig

C = TypeVar("C")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """One episode's settings: the models behind the shared interfaces, the cell, the shared interaction
    module and every method's own."""

    backends: Backends = dataclasses.field(default_factory=Backends)
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    interaction: InteractionConfig = dataclasses.field(default_factory=InteractionConfig)
    dualmanip: DualManipConfig = dataclasses.field(default_factory=DualManipConfig)
    rekep: ReKepConfig = dataclasses.field(default_factory=ReKepConfig)
    omnimanip: OmniManipConfig = dataclasses.field(default_factory=OmniManipConfig)
    clea: CLEAConfig = dataclasses.field(default_factory=CLEAConfig)


def _flatten(prefix: str, value: object) -> list[str]:
    """A nested mapping of overrides → ``--a.b value`` arguments."""
    if isinstance(value, Mapping):
        out: list[str] = []
        for k, v in value.items():
            out += _flatten(f"{prefix}.{k}" if prefix else str(k), v)
        return out
    if isinstance(value, list | tuple):
        return [f"--{prefix}", *(str(v) for v in value)]
    return [f"--{prefix}", "None" if value is None else str(value)]


def load_file(path: Path) -> list[str]:
    """A YAML or JSON file of nested overrides as command-line arguments."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read the config file {path}: {exc.strerror or exc}") from exc
    try:
        if Path(path).suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:  # yaml's and json's own errors: one line, the file named
        raise ConfigError(
            f"{path} is not valid {Path(path).suffix.lstrip('.') or 'YAML'}: {exc}".splitlines()[0]
        ) from exc
    if data is None:
        return []
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: a config file holds a mapping of fields to values, got {type(data).__name__}")
    return _flatten("", data)


def resolve(kind: type[C], overrides: Sequence[str] = (), *, file: Path | None = None, base: C | None = None) -> C:
    """``base`` (default: ``kind()``) with the file's overrides, then the command line's, applied."""
    import tyro

    args = [*(load_file(file) if file else []), *overrides]
    default = base if base is not None else kind()
    if not args:
        return default
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            return tyro.cli(
                kind,
                args=list(args),
                default=default,
                prog="dualmanip",
                config=(tyro.conf.FlagConversionOff, tyro.conf.AvoidSubcommands),
            )
    except SystemExit as exc:
        raise ConfigError(f"bad config override ({_one_line(err.getvalue())})") from exc


def _one_line(text: str) -> str:
    """tyro's boxed error message as one line."""
    lines = [re.sub(r"[─━]{2,}|-{3,}|[│╭╮╰╯├┤]", " ", line).strip() for line in text.splitlines()]
    keep = [ln for ln in lines if ln and "helptext" not in ln.lower() and " --help" not in ln]
    if not keep:
        return "see `dualmanip config --help`"
    head, body = keep[0], re.sub(r"\s+", " ", " ".join(keep[1:]))
    return f"{head}: {body}"[:300] if body else head


def to_dict(cfg: object) -> dict[str, Any]:
    """A config as plain JSON-able data (tuples as lists)."""
    d = dataclasses.asdict(cfg)  # type: ignore[call-overload]
    return json.loads(json.dumps(d, default=str))


def digest(cfg: object) -> str:
    """A short hash of a resolved config: rows with the same hash ran under the same settings."""
    return hashlib.sha256(json.dumps(to_dict(cfg), sort_keys=True).encode()).hexdigest()[:12]


__all__ = ["RunConfig", "TrackerConfig", "digest", "load_file", "resolve", "to_dict"]
