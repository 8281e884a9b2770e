"""The task-parsing step behind one interface: ``Planner.plan(instruction, catalogue, images) -> Plan``.

Two planners, chosen by name: ``embedded`` (rule-based, no model, milliseconds; the default) and ``vlm``
(an OpenAI-compatible chat endpoint: OpenAI, or a local vLLM / Ollama serving Qwen). Both return a
:class:`~dualmanip.semantic.plan.Plan` that has passed :func:`~dualmanip.semantic.plan.validate_plan`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from dualmanip.errors import UnknownNameError
from dualmanip.scene import Catalogue
from dualmanip.semantic.plan import Plan


@runtime_checkable
class Planner(Protocol):
    """Turns an instruction into stages grounded in the scene's catalogue.

    ``images`` are RGB camera frames, each (H, W, 3) uint8; planners that do not look ignore them.
    Raises :class:`~dualmanip.errors.PlanningError` (or a subclass) when it cannot produce a valid plan.
    """

    @property
    def name(self) -> str:
        """Short name recorded in every plan (``embedded``, ``vlm:<model>``)."""
        ...

    def plan(self, instruction: str, catalogue: Catalogue, images: Sequence[np.ndarray] = ()) -> Plan: ...


def _embedded(**kwargs: Any) -> Planner:
    from dualmanip.semantic.embedded_planner import EmbeddedPlanner

    return EmbeddedPlanner(**kwargs)


def _vlm(**kwargs: Any) -> Planner:
    from dualmanip.semantic.vlm import VLMConfig, VLMPlanner

    if "config" in kwargs:
        return VLMPlanner(**kwargs)
    return VLMPlanner(VLMConfig(**kwargs))


PLANNERS: dict[str, Callable[..., Planner]] = {"embedded": _embedded, "vlm": _vlm}


def register_planner(name: str, factory: Callable[..., Planner]) -> None:
    """Add a planner factory under ``name`` (raises if the name is taken)."""
    if name in PLANNERS:
        raise ValueError(f"planner {name!r} registered twice")
    PLANNERS[name] = factory


def get_planner(name: str, **kwargs: Any) -> Planner:
    """The planner registered as ``name``, built with ``kwargs`` (e.g. ``get_planner("vlm", config=cfg)``)."""
    if name not in PLANNERS:
        raise UnknownNameError("planner", name, PLANNERS)
    return PLANNERS[name](**kwargs)
