"""One exception hierarchy for the whole package.

Every error a user can cause (bad names, bad numbers, unreachable targets, missing GL) is a subclass of
:class:`DualManipError`, and its message says what was wrong and what to do. The CLI turns these into one
line on stderr and a non-zero exit code.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class DualManipError(Exception):
    """Root of every error raised on purpose by DualManip."""


class ConfigError(DualManipError):
    """A configuration value is missing, malformed or inconsistent."""


class UnknownNameError(DualManipError, KeyError):
    """A name (camera, task, method, object …) is not registered; suggests the closest ones."""

    def __init__(self, kind: str, name: str, known: Iterable[str]) -> None:
        self.kind, self.name, self.known = kind, name, sorted(known)
        close = difflib.get_close_matches(name, self.known, n=3, cutoff=0.5)
        hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        super().__init__(f"unknown {kind} {name!r}.{hint} Known: {', '.join(self.known) or '(none)'}.")

    def __str__(self) -> str:  # KeyError would repr() the message otherwise
        return str(self.args[0])


class InvalidInputError(DualManipError, ValueError):
    """An input array or value is malformed: NaN/inf, wrong shape, empty."""


class WorkspaceError(DualManipError):
    """A commanded target lies outside the robot's workspace."""


class UnreachableError(DualManipError):
    """Inverse kinematics found no joint configuration within tolerance and limits."""


class RenderBackendError(DualManipError):
    """No OpenGL backend could be initialised for off-screen rendering."""


class PlanningError(DualManipError):
    """An instruction could not be turned into a plan (no action, unknown object, unsupported relation)."""


class PlanValidationError(PlanningError):
    """A plan (from a planner or a model) broke the plan schema or named things the scene does not have."""


class VLMError(DualManipError):
    """A vision-language model endpoint failed: unreachable, server error, or no usable reply."""


class VLMTimeoutError(VLMError):
    """A vision-language model call took longer than its timeout."""


class VLMAuthError(VLMError):
    """The model endpoint refused the request's credentials (HTTP 401/403)."""


class VLMOutputError(VLMError):
    """The model kept replying with output that is not valid JSON for the requested schema."""


def require_finite(name: str, value: object) -> None:
    """Raise :class:`InvalidInputError` if ``value`` (array-like) holds NaN or inf."""
    import numpy as np

    arr = np.asarray(value, dtype=float)
    bad = ~np.isfinite(arr)
    if np.any(bad):
        raise InvalidInputError(f"{name} contains NaN or inf ({int(bad.sum())} of {arr.size} values); refusing it.")
