"""Methods by name (DualManip and the baselines), with "did you mean …?" for unknown names.

Every method is the shared interaction loop (:class:`~dualmanip.methods.interaction.InteractionMethod`)
around its own adapter, with its :class:`~dualmanip.methods.interaction.InteractionConfig`.
"""

from __future__ import annotations

from collections.abc import Callable

from dualmanip.errors import UnknownNameError
from dualmanip.methods.interaction import InteractionConfig, InteractionMethod
from dualmanip.runtime.method import Method

# Each method's settings of the interaction module. DualManip's blind-frame, unchanged-scene and deadband
# rules and its longer failure count are its own (the baselines' adaptations were built without them).
DUALMANIP_INTERACTION = InteractionConfig(
    failures_to_replan=8, plan_region="resegment", blind_points=64, unchanged=True, deadband_m=0.012
)
BASELINE_INTERACTION = InteractionConfig()
# Open loop never reacts to a scene change: no re-plan after a failed pick either, which would be
# adaptation by another name.
OPEN_LOOP_INTERACTION = InteractionConfig(max_replans=0, failures_to_replan=10)


def _dualmanip() -> Method:
    from dualmanip.methods.dualmanip import DualManipAdapter

    return InteractionMethod(DualManipAdapter(), DUALMANIP_INTERACTION)


def _rekep() -> Method:
    from dualmanip.methods.rekep import ReKep

    return InteractionMethod(ReKep(), BASELINE_INTERACTION)


def _omnimanip() -> Method:
    from dualmanip.methods.omnimanip import OmniManip

    return InteractionMethod(OmniManip(), BASELINE_INTERACTION)


def _clea() -> Method:
    from dualmanip.methods.clea import CLEA

    return InteractionMethod(CLEA(profile="gpt"), BASELINE_INTERACTION)


def _clea_qwen() -> Method:
    from dualmanip.methods.clea import CLEA

    return InteractionMethod(CLEA(profile="qwen"), BASELINE_INTERACTION)


def _open_loop() -> Method:
    from dualmanip.methods.open_loop import OpenLoop

    return InteractionMethod(OpenLoop(), OPEN_LOOP_INTERACTION)


METHODS: dict[str, Callable[[], Method]] = {
    "dualmanip": _dualmanip,
    "rekep": _rekep,
    "omnimanip": _omnimanip,
    "clea": _clea,
    "clea-qwen": _clea_qwen,
    "open-loop": _open_loop,
}


def register_method(name: str, factory: Callable[[], Method]) -> None:
    if name in METHODS:
        raise ValueError(f"method {name!r} registered twice")
    METHODS[name] = factory


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise UnknownNameError("method", name, METHODS)
    return METHODS[name]()
