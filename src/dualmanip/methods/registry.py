"""Methods by name (DualManip and the baselines), with "did you mean …?" for unknown names.

Every method is the shared interaction loop (:class:`~dualmanip.methods.interaction.InteractionMethod`)
around its own adapter, with its :class:`~dualmanip.methods.interaction.InteractionConfig`.
"""

from __future__ import annotations

from collections.abc import Callable

from dualmanip.errors import ConfigError, UnknownNameError
from dualmanip.methods.adapter import Adapter
from dualmanip.methods.interaction import InteractionMethod
from dualmanip.methods.rules import InteractionConfig
from dualmanip.runtime.method import Method

# One interaction module for every method: the same settings. Open loop alone never re-plans (a re-plan
# after a scene change, or after a failed pick, would be adaptation by another name).
INTERACTION = InteractionConfig()
OPEN_LOOP_INTERACTION = InteractionConfig(max_replans=0)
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


def _adapter(name: str) -> Adapter:
    if name == "dualmanip":
        from dualmanip.methods.dualmanip import DualManipAdapter

        return DualManipAdapter()
    if name == "rekep":
        from dualmanip.methods.rekep import ReKep

        return ReKep()
    if name == "omnimanip":
        from dualmanip.methods.omnimanip import OmniManip

        return OmniManip()
    if name in ("clea", "clea-qwen"):
        from dualmanip.methods.clea import CLEA

        return CLEA(profile="gpt" if name == "clea" else "qwen")
    from dualmanip.methods.open_loop import OpenLoop

    return OpenLoop()


def interaction_config(method: str, preset: str = "shared") -> InteractionConfig:
    """A method's interaction-module settings: ``shared`` (the default: one setting for every method) or
    ``per-method`` (each method's settings before they were unified)."""
    if preset not in INTERACTION_PRESETS:
        raise UnknownNameError("interaction preset", preset, INTERACTION_PRESETS)
    if preset == "per-method":
        return PER_METHOD.get(method, _BASELINE)
    return OPEN_LOOP_INTERACTION if method == "open-loop" else INTERACTION


def _factory(name: str) -> Callable[[], Method]:
    return lambda: InteractionMethod(_adapter(name), interaction_config(name))


METHODS: dict[str, Callable[[], Method]] = {
    name: _factory(name) for name in ("dualmanip", "rekep", "omnimanip", "clea", "clea-qwen", "open-loop")
}


def register_method(name: str, factory: Callable[[], Method]) -> None:
    if name in METHODS:
        raise ValueError(f"method {name!r} registered twice")
    METHODS[name] = factory


def get_method(name: str, *, interaction: str = "shared") -> Method:
    """A fresh method by name; ``interaction``: its interaction-module preset (see :func:`interaction_config`)."""
    if name not in METHODS:
        raise UnknownNameError("method", name, METHODS)
    method = METHODS[name]()
    if interaction != "shared":
        if not isinstance(method, InteractionMethod):
            raise ConfigError(f"method {name!r} is not built on the interaction loop: it has no {interaction!r} preset")
        method.config = interaction_config(name, interaction)
    return method
