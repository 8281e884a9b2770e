"""How a method's computation is charged to simulated time: ``measured`` or ``modelled``.

Every piece of local work a method does inside the loop (a segmentation, a warm-started correspondence
update, a heading search, an ICP fit, a feasibility check, a release-pose solve, …) is done inside
``meter.work(kind)`` (:class:`WorkMeter`), which records its *kind* and its wall time. What the loop then
charges for that work depends on the mode:

``measured``  the wall time, as measured on this machine in this run (the default: the honest figure
              for the machine at hand, but it varies with the machine's load, so the same seed can
              end differently between runs);
``modelled``  the cost of each kind from a :class:`LatencyProfile` of this machine (the median wall
              time of that kind of work, measured once by ``dualmanip latency --methods all
              --save-profile FILE``). An episode pays for the work it actually did: a heading search is
              charged a search, a warm update a warm update. Together with the semantic path sequenced
              in simulated time (:class:`~dualmanip.runtime.async_worker.AsyncWorker`), this makes an
              episode exactly reproducible.

Costs are looked up per object and kind (``"soft_snake/dualmanip.warm"``), falling back to the kind
pooled over every object (``"*/dualmanip.warm"``). A kind the profile has never seen is a
:class:`~dualmanip.errors.ConfigError` that says how to make a profile that has it.

A call to a real model (a VLM endpoint, SAM 3, AnyGrasp; kinds under :data:`MODEL_CALL`) is charged its
measured wall time in either mode: no profile can say how long someone else's server takes.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Literal, NamedTuple

import numpy as np

from dualmanip.errors import ConfigError

LatencyMode = Literal["measured", "modelled"]
LATENCY_MODES: tuple[LatencyMode, ...] = ("measured", "modelled")
PROFILE_SCHEMA = "dualmanip-latency-profile/1"
ANY_OBJECT = "*"
FEASIBILITY = "feasibility"  # the kinds of the shared feasibility check start with this
MODEL_CALL = "model."  # the kinds of a real model's calls start with this: always charged as measured


def feasibility_kind(verdict: object) -> str:
    """``feasibility.ik`` (passed, IK solved), ``feasibility.ik-refused`` (refused at reachability: IK
    restarts, the dear case) or ``feasibility.geometry`` (refused by a geometric check before IK)."""
    checks = getattr(verdict, "checks", {})
    if getattr(verdict, "feasible", False):
        return f"{FEASIBILITY}.ik"
    return f"{FEASIBILITY}.ik-refused" if "reachability" in checks else f"{FEASIBILITY}.geometry"


def check_mode(mode: str) -> LatencyMode:
    if mode not in LATENCY_MODES:
        raise ConfigError(f"--latency must be one of {', '.join(LATENCY_MODES)}, got {mode!r}")
    return mode


class WorkItem(NamedTuple):
    """One piece of work: its kind (``"dualmanip.warm"``), the object it was about, its wall time (s)."""

    kind: str
    object_name: str
    wall_s: float


@dataclass
class Work:
    """The kind of the work block in progress; the block may rename it once it knows (a search, not a
    warm update; a feasibility check that reached IK)."""

    kind: str


_SINKS: list[list[WorkItem]] = []  # open collect_work() blocks (profiling), innermost last


@contextmanager
def collect_work() -> Iterator[list[WorkItem]]:
    """Every :class:`WorkItem` recorded by any meter while the block runs (in this process and thread of
    control): what ``dualmanip latency --save-profile`` builds a profile from."""
    sink: list[WorkItem] = []
    _SINKS.append(sink)
    try:
        yield sink
    finally:
        _SINKS.remove(sink)


class WorkMeter:
    """Records the kinds and wall times of the work done for one output (one update, one solve).

    Blocks may nest: a block's wall time is its own, without the blocks inside it (an update that
    segments the frame is charged a segmentation and the rest of the update, not the segmentation twice).
    """

    def __init__(self, object_name: str = ANY_OBJECT) -> None:
        self.object_name = object_name
        self.items: list[WorkItem] = []
        self._inner_s: list[float] = []  # per open block: the wall time of the blocks inside it so far

    @contextmanager
    def work(self, kind: str) -> Iterator[Work]:
        """``with meter.work("segmentation"): ...`` — the block is one piece of work of that kind."""
        w = Work(kind)
        self._inner_s.append(0.0)
        t0 = time.perf_counter()
        try:
            yield w
        finally:
            total = time.perf_counter() - t0
            inner = self._inner_s.pop()
            if self._inner_s:
                self._inner_s[-1] += total
            item = WorkItem(w.kind, self.object_name, max(0.0, total - inner))
            self.items.append(item)
            for sink in _SINKS:
                sink.append(item)

    def until_proposal(self) -> list[WorkItem]:
        """The work up to the proposed grasp: everything but the shared feasibility check."""
        return [i for i in self.items if not i.kind.startswith(FEASIBILITY)]

    def add(self, other: WorkMeter) -> None:
        self.items.extend(other.items)

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(i.kind for i in self.items)

    @property
    def wall_s(self) -> float:
        return float(sum(i.wall_s for i in self.items))


@dataclass(frozen=True)
class LatencyProfile:
    """Median wall time (s) per ``"object/kind"`` (and per ``"*/kind"``, pooled) on one machine."""

    costs_s: Mapping[str, float]
    machine: str = ""
    revision: str = ""
    samples: Mapping[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for k, v in self.costs_s.items():
            if "/" not in k or not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise ConfigError(f"latency profile entry {k!r}: {v!r} is not 'object/kind': seconds ≥ 0")
        object.__setattr__(self, "costs_s", MappingProxyType(dict(self.costs_s)))
        object.__setattr__(self, "samples", MappingProxyType(dict(self.samples)))

    def cost_s(self, object_name: str, kind: str) -> float:
        for key in (f"{object_name}/{kind}", f"{ANY_OBJECT}/{kind}"):
            if key in self.costs_s:
                return float(self.costs_s[key])
        raise ConfigError(
            f"the latency profile has no cost for {kind!r} (object {object_name!r}); make one that has it with "
            "`dualmanip latency --methods all --save-profile FILE` and pass it with --latency-profile FILE"
        )

    def charge_s(self, items: Iterable[WorkItem]) -> float:
        return float(sum(self.cost_s(i.object_name, i.kind) for i in items))

    @property
    def digest(self) -> str:
        """A short hash of the costs: stored rows say which profile charged them."""
        blob = json.dumps(dict(sorted(self.costs_s.items())), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:12]

    @classmethod
    def from_items(cls, items: Iterable[WorkItem], *, machine: str = "", revision: str = "") -> LatencyProfile:
        """The median wall time of every (object, kind) seen, and of every kind pooled over objects."""
        groups: dict[str, list[float]] = defaultdict(list)
        for i in items:
            if i.kind.startswith(MODEL_CALL):
                continue  # a real model's calls are charged as measured, never from a profile
            groups[f"{i.object_name}/{i.kind}"].append(i.wall_s)
            groups[f"{ANY_OBJECT}/{i.kind}"].append(i.wall_s)
        costs = {k: round(float(np.median(v)), 6) for k, v in sorted(groups.items())}
        return cls(costs, machine, revision, {k: len(v) for k, v in sorted(groups.items())})

    def to_dict(self) -> dict[str, object]:
        return {
            "schema": PROFILE_SCHEMA,
            "machine": self.machine,
            "revision": self.revision,
            "costs_s": dict(self.costs_s),
            "samples": dict(self.samples),
        }

    def save(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1, sort_keys=False) + "\n")
        return path

    @classmethod
    def load(cls, path: Path) -> LatencyProfile:
        try:
            d = json.loads(Path(path).read_text())
        except FileNotFoundError as exc:
            raise ConfigError(f"no latency profile at {path}") from exc
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path} is not a latency profile ({exc})") from exc
        if not isinstance(d, dict) or d.get("schema") != PROFILE_SCHEMA or not isinstance(d.get("costs_s"), dict):
            raise ConfigError(f"{path} is not a latency profile (schema {PROFILE_SCHEMA!r} with 'costs_s')")
        return cls(d["costs_s"], str(d.get("machine", "")), str(d.get("revision", "")), d.get("samples", {}))


DEFAULT_PROFILE_NAME = "latency_profile_2core_cpu.json"


def default_profile() -> LatencyProfile:
    """The profile shipped with the package: this project's 2-core CPU reference machine."""
    ref = resources.files("dualmanip") / "assets" / DEFAULT_PROFILE_NAME
    with resources.as_file(ref) as p:
        return LatencyProfile.load(p)


@dataclass(frozen=True)
class LatencyModel:
    """Charges a :class:`WorkMeter`'s work in the chosen mode (see the module docstring)."""

    mode: LatencyMode = "measured"
    profile: LatencyProfile | None = None

    def __post_init__(self) -> None:
        check_mode(self.mode)
        if self.mode == "modelled" and self.profile is None:
            object.__setattr__(self, "profile", default_profile())

    @property
    def sequenced(self) -> bool:
        """Whether slow jobs (the semantic path, model calls) run in step with simulated time (no thread)."""
        return self.mode == "modelled"

    def charge_s(self, meter: WorkMeter | Iterable[WorkItem]) -> float:
        items = meter.items if isinstance(meter, WorkMeter) else list(meter)
        if self.mode == "measured":
            return float(sum(i.wall_s for i in items))
        assert self.profile is not None
        calls = [i for i in items if i.kind.startswith(MODEL_CALL)]
        local = [i for i in items if not i.kind.startswith(MODEL_CALL)]
        return float(sum(i.wall_s for i in calls)) + self.profile.charge_s(local)

    def describe(self) -> dict[str, object]:
        """What a stored row records about how its latency was charged."""
        if self.mode == "measured" or self.profile is None:
            return {"mode": self.mode}
        return {"mode": self.mode, "profile": self.profile.digest, "profile_machine": self.profile.machine}
