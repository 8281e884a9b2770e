"""Methods by name (DualManip and the baselines), with "did you mean …?" for unknown names.

Every method is the shared interaction loop (:class:`~dualmanip.methods.interaction.InteractionMethod`)
around its own adapter, with its :class:`~dualmanip.methods.interaction.InteractionConfig`.
"""

from __future__ import annotations

from collections.abc import Callable

from dualmanip.errors import UnknownNameError
from dualmanip.methods.interaction import InteractionConfig, InteractionMethod
from dualmanip.runtime.method import Method

# One interaction module for every method: the same settings. Open loop alone never re-plans (a re-plan
# after a scene change, or after a failed pick, would be adaptation by another name).
INTERACTION = InteractionConfig()
OPEN_LOOP_INTERACTION = InteractionConfig(max_replans=0)


def _dualmanip() -> Method:
    from dualmanip.methods.dualmanip import DualManipAdapter

    return InteractionMethod(DualManipAdapter(), INTERACTION)


def _rekep() -> Method:
    from dualmanip.methods.rekep import ReKep

    return InteractionMethod(ReKep(), INTERACTION)


def _omnimanip() -> Method:
    from dualmanip.methods.omnimanip import OmniManip

    return InteractionMethod(OmniManip(), INTERACTION)


def _clea() -> Method:
    from dualmanip.methods.clea import CLEA

    return InteractionMethod(CLEA(profile="gpt"), INTERACTION)


def _clea_qwen() -> Method:
    from dualmanip.methods.clea import CLEA

    return InteractionMethod(CLEA(profile="qwen"), INTERACTION)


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
