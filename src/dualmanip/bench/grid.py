"""The benchmark grid: which (task, setting, method, seed) episodes make up the paper's tables.

Table I: the six tasks in ``static`` × ReKep, OmniManip, CLEA, DualManip (Open-loop is the initial grasp
executed unchanged, identical to the others in a static scene, so the paper leaves it out).
Table II: the three general tasks in ``single-change`` and ``continuous`` × the four plus Open-loop.
Table III: adaptation latency under a single change, CLEA with both latency profiles: ``clea-qwen`` runs
in the single-change cells only.

Seeds are ``seed_offset + 0 … trials-1`` for every cell, so a larger ``--trials`` extends a finished run
(the store keeps what is done) and every method sees the same perturbations.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

from dualmanip.errors import ConfigError, UnknownNameError
from dualmanip.runtime.method import LatencyPolicy

if TYPE_CHECKING:
    from dualmanip.config import RunConfig
from dualmanip.sim.tasks.base import SETTINGS

STATIC_METHODS = ("rekep", "omnimanip", "clea", "dualmanip")
DYNAMIC_METHODS = ("rekep", "omnimanip", "clea", "open-loop", "dualmanip")
LATENCY_ONLY = ("clea-qwen",)  # Table III's second CLEA profile
DYNAMIC_SETTINGS = ("single-change", "continuous")


@dataclass(frozen=True, order=True)
class EpisodeSpec:
    """One benchmark episode. ``max_episode_s`` None: the task's own time limit; ``latency``: how its
    computation is charged (the same for every episode of a store)."""

    task: str
    setting: str
    method: str
    seed: int
    max_episode_s: float | None = None
    latency: LatencyPolicy = field(default_factory=LatencyPolicy, compare=False)
    interaction: str = field(default="shared", compare=False)  # the methods' interaction-module preset
    config: RunConfig | None = field(default=None, compare=False)  # None: every setting at its default

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.task, self.setting, self.method, self.seed)

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


PAPER_ORDER = (
    "snake-placement",
    "toy-positioning",
    "block-placement",
    "ram-insertion",
    "gpu-insertion",
    "fan-placement",
)


def _ordered_tasks() -> list[str]:
    """Registered tasks, the paper's six in the paper's order first."""
    from dualmanip.sim.tasks.registry import all_task_names

    names = all_task_names()
    return [t for t in PAPER_ORDER if t in names] + [t for t in names if t not in PAPER_ORDER]


def tasks_by_category() -> dict[str, list[str]]:
    """{"general": [...], "assembly": [...]}, in the paper's order."""
    from dualmanip.sim.tasks.registry import get_task

    names = _ordered_tasks()
    out: dict[str, list[str]] = {"general": [], "assembly": []}
    for n in names:
        out[get_task(n).category].append(n)
    return out


def paper_cells(
    tasks: Sequence[str] | None = None, settings: Sequence[str] | None = None, methods: Sequence[str] | None = None
) -> list[tuple[str, str, str]]:
    """(task, setting, method) cells of Tables I–III, optionally restricted to the given names (each name
    checked against the registries, with "did you mean …?")."""
    from dualmanip.methods.registry import METHODS

    known_tasks = _ordered_tasks()
    for t in tasks or ():
        if t not in known_tasks:
            raise UnknownNameError("task", t, known_tasks)
    for s in settings or ():
        if s not in SETTINGS:
            raise UnknownNameError("setting", s, SETTINGS)
    for m in methods or ():
        if m not in METHODS:
            raise UnknownNameError("method", m, METHODS)
    cat = tasks_by_category()
    # The paper's six unless tasks are named: a user object's or a plugin's tasks join when asked for.
    chosen = set(tasks) if tasks else set(PAPER_ORDER)
    cells: list[tuple[str, str, str]] = []
    for t in (t for t in known_tasks if t in chosen):
        cells += [(t, "static", m) for m in STATIC_METHODS]
    for t in (t for t in cat["general"] if t in chosen):
        for s in DYNAMIC_SETTINGS:
            cells += [(t, s, m) for m in DYNAMIC_METHODS]
        cells += [(t, "single-change", m) for m in LATENCY_ONLY]
    keep = [
        c
        for c in cells
        if (not tasks or c[0] in tasks) and (not settings or c[1] in settings) and (not methods or c[2] in methods)
    ]
    if not keep:
        raise ConfigError("the selection leaves no benchmark cell (the paper's grid has none of that combination)")
    return keep


def episodes(
    cells: Iterable[tuple[str, str, str]],
    trials: int,
    *,
    seed_offset: int = 0,
    max_episode_s: float | None = None,
    latency: LatencyPolicy = LatencyPolicy(),
    interaction: str = "shared",
    config: RunConfig | None = None,
) -> list[EpisodeSpec]:
    if trials < 1:
        raise ConfigError(f"--trials must be at least 1, got {trials}")
    cells = list(cells)
    return [
        EpisodeSpec(t, s, m, seed_offset + i, max_episode_s, latency, interaction, config)
        for i in range(trials)
        for (t, s, m) in cells
    ]  # trial-major: an interrupted run has a few trials of every cell rather than every trial of a few


QUICK_CELLS = [
    ("block-placement", "static", "dualmanip"),
    ("block-placement", "single-change", "dualmanip"),
    ("block-placement", "single-change", "omnimanip"),
    ("block-placement", "single-change", "open-loop"),
]
