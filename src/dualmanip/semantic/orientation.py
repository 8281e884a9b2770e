"""The interaction direction of a region: ``OrientationEstimator.orient(points, description) -> unit vector``.

Two estimators, chosen by name with :func:`get_orientation`: the embedded :class:`GeometricOrientation`
(the principal axis for slots, edges and elongated parts; the normal for seats and openings) and the Sofar
adaptor :class:`SofarOrientation` (the paper's semantic orientation model; needs Sofar installed).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from dualmanip.errors import ConfigError, UnknownNameError
from dualmanip.semantic.pointsets import region_frame
from dualmanip.types import FloatArray

# Words of a region description that make its interaction direction an axis along it, not its normal.
AXIS_CUES = frozenset(
    ["slot", "groove", "edge", "rail", "connector", "contacts", "bar", "stick", "handle", "axis", "along", "length"]
    + ["tab"]
)


@runtime_checkable
class OrientationEstimator(Protocol):
    """The task-conditioned direction of a region: ``orient(points (N, 3) world, description) -> (3,) unit``."""

    @property
    def name(self) -> str: ...

    def orient(self, points: FloatArray, description: str) -> FloatArray: ...


def _words(text: str) -> set[str]:
    return {w.strip(".,;:()'\"").lower() for w in text.split()}


def wants_axis(description: str) -> bool:
    """Whether a region description asks for an axis along the region (slot, edge …) rather than a normal."""
    return bool(_words(description) & AXIS_CUES)


@dataclass(frozen=True)
class GeometricOrientation:
    """Embedded orientation: the principal axis for slots, edges and elongated parts, else the normal.

    An axis is signed towards the end with more of the region (the bracket end of a PCIe slot); a normal
    points up. ``weights`` (N,) may weight the points (see :func:`region_points`)."""

    @property
    def name(self) -> str:
        return "geometric"

    def orient(self, points: FloatArray, description: str, weights: FloatArray | None = None) -> FloatArray:
        frame = region_frame(points, weights)
        if wants_axis(description):
            axis = frame.axes_world[:, 0]
            return axis * (1.0 if frame.skew_m >= 0 else -1.0)
        return frame.axes_world[:, 2]


SOFAR_ENV = "DUALMANIP_SOFAR_PATH"


class SofarOrientation:
    """Adaptor for Sofar (semantic orientation from language); this build has no Sofar bridge.

    The interface is :meth:`orient` (world points and a region description → a unit vector in the world
    frame). Constructing it raises :class:`ConfigError` unless Sofar is installed (``import sofar``) and
    ``DUALMANIP_SOFAR_PATH`` (or ``path``) points at its checkpoint; even then :meth:`orient` raises until
    the bridge to Sofar's inference API is written, so nothing silently falls back to the embedded one.
    """

    def __init__(self, path: str | os.PathLike[str] | None = None) -> None:
        where = path if path is not None else os.environ.get(SOFAR_ENV)
        try:
            import sofar  # noqa: F401
        except ImportError:
            raise ConfigError(
                "the Sofar orientation model is not installed: install Sofar (github.com/qizekun/SoFar) in this "
                f"environment and set {SOFAR_ENV} to its checkpoint, or use the 'geometric' orientation"
            ) from None
        if not where or not os.path.exists(where):
            raise ConfigError(f"Sofar is installed but {SOFAR_ENV} does not name its checkpoint (got {where!r})")
        self.path = str(where)

    @property
    def name(self) -> str:
        return "sofar"

    def orient(self, points: FloatArray, description: str) -> FloatArray:
        raise ConfigError(
            "the Sofar adaptor has no inference bridge in this build; use the 'geometric' orientation estimator"
        )


ORIENTATIONS: dict[str, Callable[..., OrientationEstimator]] = {
    "geometric": GeometricOrientation,
    "sofar": SofarOrientation,
}


def get_orientation(name: str, **kwargs: Any) -> OrientationEstimator:
    if name not in ORIENTATIONS:
        raise UnknownNameError("orientation estimator", name, ORIENTATIONS)
    return ORIENTATIONS[name](**kwargs)


# -- grounding ----------------------------------------------------------------------------------------------
