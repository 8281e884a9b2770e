"""The task registry: a plain dict, ``register_task`` and ``get_task`` with "did you mean …?".

Three sources, in this order: the built-in task modules; Python modules named by the ``dualmanip.tasks``
entry point group (a package of the user's declares ``[project.entry-points."dualmanip.tasks"]
mytask = "mypkg.mytask"``; importing the module registers its tasks, see docs/own-objects.md); and the
generic tasks of every object in the user directory (``dualmanip object add``), read afresh each call.
"""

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


_PLUGINS_LOADED = False


def _load_plugins() -> None:
    """Import every ``dualmanip.tasks`` entry point once; a broken plugin is a clear error, not a traceback."""
    global _PLUGINS_LOADED
    if _PLUGINS_LOADED:
        return
    _PLUGINS_LOADED = True
    from importlib.metadata import entry_points

    from dualmanip.errors import ConfigError

    for ep in entry_points(group="dualmanip.tasks"):
        try:
            ep.load()
        except Exception as exc:  # a user's module may fail in any way
            raise ConfigError(
                f"task plugin {ep.name!r} ({ep.value}) failed to load: {type(exc).__name__}: {exc}"
            ) from exc


def _user_tasks() -> dict[str, Callable[[], Task]]:
    from dualmanip.objects.store import list_objects
    from dualmanip.sim.tasks.user_objects import tasks_for

    return {cls.name: cls for spec in list_objects() for cls in tasks_for(spec)}


def _all() -> dict[str, Callable[[], Task]]:
    _load_builtin()
    _load_plugins()
    return {**_user_tasks(), **TASKS}


def all_task_names() -> list[str]:
    return list(_all())


def get_task(name: str) -> Task:
    tasks = _all()
    if name not in tasks:
        raise UnknownNameError("task", name, tasks)
    return tasks[name]()


def check_setting(setting: str) -> Setting:
    if setting not in SETTINGS:
        raise UnknownNameError("setting", setting, SETTINGS)
    return setting
