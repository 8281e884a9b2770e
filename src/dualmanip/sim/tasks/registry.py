"""The task registry: a plain dict, ``register_task`` and ``get_task`` with "did you mean …?"."""

from __future__ import annotations

from collections.abc import Callable

from dualmanip.errors import UnknownNameError
from dualmanip.sim.tasks.base import SETTINGS, Setting, Task

TASKS: dict[str, Callable[[], Task]] = {}


def register_task(factory: Callable[[], Task]) -> Callable[[], Task]:
    """Class decorator: ``@register_task class SnakePlacement(Task): name = "snake-placement" …``."""
    name = factory.name  # type: ignore[attr-defined]
    if name in TASKS:
        raise ValueError(f"task {name!r} registered twice")
    TASKS[name] = factory
    return factory


def _load_builtin() -> None:
    # Importing the task modules registers them.
    from dualmanip.sim.tasks import (  # noqa: F401
        block_placement,
        fan_placement,
        gpu_insertion,
        ram_insertion,
        snake_placement,
        toy_positioning,
    )


def all_task_names() -> list[str]:
    _load_builtin()
    return list(TASKS)


def get_task(name: str) -> Task:
    _load_builtin()
    if name not in TASKS:
        raise UnknownNameError("task", name, TASKS)
    return TASKS[name]()


def check_setting(setting: str) -> Setting:
    if setting not in SETTINGS:
        raise UnknownNameError("setting", setting, SETTINGS)
    return setting
