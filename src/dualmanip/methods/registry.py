"""Methods by name (DualManip and the baselines), with "did you mean …?" for unknown names.

Every method is the shared interaction loop (:class:`~dualmanip.methods.interaction.InteractionMethod`)
around its own adapter, with its :class:`~dualmanip.methods.interaction.InteractionConfig`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

from dualmanip.errors import ConfigError, UnknownNameError
from dualmanip.methods.adapter import Adapter
from dualmanip.methods.interaction import InteractionMethod
from dualmanip.methods.rules import InteractionConfig
from dualmanip.runtime.method import Method

if TYPE_CHECKING:
    from dualmanip.config import RunConfig

# One interaction module for every method: the same settings. Open loop alone never re-plans (a re-plan
# after a scene change, or after a failed pick, would be adaptation by another name).
INTERACTION = InteractionConfig()
# The settings each method had before they were unified (2026-12-22), kept for the paired comparison of the
# two: DualManip's blind-frame, unchanged-scene and deadband rules, longer failure count and re-segmented
# plan region were its own; the baselines had none of them.
PER_METHOD = {
    "dualmanip": INTERACTION,
    "open-loop": InteractionConfig(
        max_replans=0, failures_to_replan=10, plan_region="carry", blind_points=0, unchanged=False, deadband_m=0.0
    ),
}
_BASELINE = InteractionConfig(
    failures_to_replan=4, plan_region="carry", blind_points=0, unchanged=False, deadband_m=0.0
)
INTERACTION_PRESETS = ("shared", "per-method")


def _adapter(name: str, config: RunConfig | None) -> Adapter:
    """The method's adapter, with its own config from ``config`` (None: the defaults)."""
    if name == "dualmanip":
        from dualmanip.methods.dualmanip import DualManipAdapter, DualManipConfig

        return DualManipAdapter(config.dualmanip if config else DualManipConfig())
    if name == "rekep":
        from dualmanip.methods.rekep import ReKep, ReKepConfig

        return ReKep(config.rekep if config else ReKepConfig())
    if name == "omnimanip":
        from dualmanip.methods.omnimanip import OmniManip, OmniManipConfig

        return OmniManip(config.omnimanip if config else OmniManipConfig())
    if name in ("clea", "clea-qwen"):
        from dualmanip.methods.clea import CLEA, CLEAConfig

        return CLEA(config.clea if config else CLEAConfig(), profile="gpt" if name == "clea" else "qwen")
    from dualmanip.methods.open_loop import OpenLoop

    return OpenLoop()


def interaction_config(
    method: str, preset: str = "shared", shared: InteractionConfig = INTERACTION
) -> InteractionConfig:
    """A method's interaction-module settings: ``shared`` (the default: ``shared`` for every method, open loop
    never re-planning) or ``per-method`` (each method's settings before they were unified)."""
    if preset not in INTERACTION_PRESETS:
        raise UnknownNameError("interaction preset", preset, INTERACTION_PRESETS)
    if preset == "per-method":
        return PER_METHOD.get(method, _BASELINE)
    return replace(shared, max_replans=0) if method == "open-loop" else shared


def _factory(name: str) -> Callable[[], Method]:
    return lambda: InteractionMethod(_adapter(name, None), interaction_config(name))


_BUILT_IN = ("dualmanip", "rekep", "omnimanip", "clea", "clea-qwen", "open-loop")
METHODS: dict[str, Callable[[], Method]] = {name: _factory(name) for name in _BUILT_IN}


def register_method(name: str, factory: Callable[[], Method]) -> None:
    if name in METHODS:
        raise ValueError(f"method {name!r} registered twice")
    METHODS[name] = factory


def get_method(name: str, *, interaction: str = "shared", config: RunConfig | None = None) -> Method:
    """A fresh method by name. ``config``: the run's settings (the interaction module's and the method's own;
    None: the defaults; a method registered from outside keeps its own); ``interaction``: the
    interaction-module preset (see :func:`interaction_config`)."""
    if name not in METHODS:
        raise UnknownNameError("method", name, METHODS)
    if name in _BUILT_IN:
        shared = config.interaction if config is not None else INTERACTION
        return InteractionMethod(_adapter(name, config), interaction_config(name, interaction, shared))
    if interaction != "shared":  # a method registered from outside builds its own loop and settings
        raise ConfigError(f"method {name!r} is registered from outside: it has no {interaction!r} preset")
    return METHODS[name]()
