"""Methods by name (DualManip and the baselines), with "did you mean …?" for unknown names."""

from __future__ import annotations

from collections.abc import Callable

from dualmanip.errors import UnknownNameError
from dualmanip.runtime.method import Method


def _dualmanip() -> Method:
    from dualmanip.methods.dualmanip import DualManip

    return DualManip()


def _rekep() -> Method:
    from dualmanip.methods.rekep import ReKep

    return ReKep()


def _omnimanip() -> Method:
    from dualmanip.methods.omnimanip import OmniManip

    return OmniManip()


def _clea() -> Method:
    from dualmanip.methods.clea import CLEA

    return CLEA(profile="gpt")


def _clea_qwen() -> Method:
    from dualmanip.methods.clea import CLEA

    return CLEA(profile="qwen")


def _open_loop() -> Method:
    from dualmanip.methods.open_loop import OpenLoop

    return OpenLoop()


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
