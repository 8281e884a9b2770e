"""Camera frames drawn when first read: the same images, without drawing the ones nobody reads.

On software GL a frame's two render passes (colour; geom ids with their depth buffer) are most of an
episode's wall time, and most frames are never read whole: a busy tracking worker skips the frames that
arrive while it works, and most readers want depth and masks, not colour. A :class:`DeferredFrame` keeps
a copy of the simulator's state at its time and draws each pass on first read of a field that needs it
(``rgb``; ``depth_m`` or ``segmentation``), which gives exactly the eager frame's arrays: the same scene,
and the depth noise's random draws taken at capture, in capture order, so the noise stream of the
episode is the eager one's.

Draw in the thread that captured (the GL context is current there) while the rig is open: so this is
for sequenced (``--latency modelled``) episodes, whose slow work runs in the loop's own thread.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from dualmanip.errors import DualManipError
from dualmanip.sim.depth_noise import NoiseDraws, StereoDepthNoise
from dualmanip.types import CameraFrame

if TYPE_CHECKING:
    import mujoco

    from dualmanip.sim.cameras import CameraRig

_LATER = object()  # a field not drawn yet


class Capture:
    """One camera at one instant: the state copy to draw from, and what each pass gave once drawn."""

    __slots__ = ("_depth_ids", "_rgb", "camera", "draws", "noise", "rig", "state", "thread")

    def __init__(
        self,
        rig: CameraRig,
        camera: str,
        state: mujoco.MjData,
        noise: StereoDepthNoise | None,
        draws: NoiseDraws | None,
    ) -> None:
        self.rig, self.camera, self.state, self.noise, self.draws = rig, camera, state, noise, draws
        self.thread = threading.get_ident()
        self._rgb: NDArray[np.uint8] | None = None
        self._depth_ids: tuple[NDArray[np.float32], NDArray[np.int32]] | None = None

    def _check_thread(self) -> None:
        if threading.get_ident() != self.thread:
            raise DualManipError(
                "a deferred camera frame was read outside the control loop's thread; deferred frames are "
                "for sequenced (modelled-latency) episodes only"
            )

    def read(self, name: str) -> Any:
        """The field ``name`` (``rgb``, ``depth_m`` or ``segmentation``), drawing its pass the first time."""
        if name == "rgb":
            if self._rgb is None:
                self._check_thread()
                self._rgb = self.rig._draw_colour(self.state, self.camera)
            return self._rgb
        if self._depth_ids is None:
            self._check_thread()
            self._depth_ids = self.rig._draw_depth_ids(self.state, self.camera, self.noise, self.draws)
            self.draws = None  # spent
        return self._depth_ids[0] if name == "depth_m" else self._depth_ids[1]


class _Drawn:
    """A :class:`DeferredFrame` field: its capture's on first read, then kept on the frame."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name, self.key = name, "_" + name

    def __get__(self, obj: object, owner: type | None = None) -> Any:
        if obj is None:
            return None
        d = obj.__dict__
        value = d[self.key]
        if value is _LATER:
            value = d[self.key] = d["_capture"].read(self.name)
        return value

    def __set__(self, obj: object, value: object) -> None:
        obj.__dict__[self.key] = value


@dataclass(frozen=True, eq=False)
class DeferredFrame(CameraFrame):
    """A :class:`~dualmanip.types.CameraFrame` whose images are drawn when first read (module docstring)."""

    @classmethod
    def of(cls, capture: Capture, **fields: Any) -> DeferredFrame:
        """A frame of ``capture`` with its cheap fields (camera, time_s, intrinsics, T_world_cam) given."""
        frame = cls(rgb=_LATER, depth_m=_LATER, segmentation=_LATER, **fields)  # type: ignore[arg-type]
        frame.__dict__["_capture"] = capture
        return frame

    @property
    def drawn(self) -> tuple[bool, bool]:
        """Whether the colour pass and the depth-and-ids pass have been drawn (for tests and profiles)."""
        cap: Capture = self.__dict__["_capture"]
        return cap._rgb is not None, cap._depth_ids is not None

    def without_segmentation(self) -> DeferredFrame:
        """This frame without its id image, nothing drawn (``dataclasses.replace`` would draw every pass)."""
        out = object.__new__(DeferredFrame)
        out.__dict__.update(self.__dict__)
        out.__dict__["_segmentation"] = None
        return out

    def __getstate__(self) -> dict[str, object]:
        """A copied or pickled frame carries its images, not the GL context behind them."""
        state = {k: v for k, v in self.__dict__.items() if k != "_capture"}
        for name in ("rgb", "depth_m", "segmentation"):
            state["_" + name] = getattr(self, name)
        return state


for _name in ("rgb", "depth_m", "segmentation"):
    _field = _Drawn()
    _field.__set_name__(DeferredFrame, _name)
    setattr(DeferredFrame, _name, _field)


def carries_ids(frame: CameraFrame) -> bool:
    """Whether ``frame`` has (or will draw) a geom-id image, without drawing it."""
    if isinstance(frame, DeferredFrame):
        return frame.__dict__["_segmentation"] is not None
    return frame.segmentation is not None


def without_segmentation(frame: CameraFrame) -> CameraFrame:
    """``frame`` with ``segmentation=None``; a deferred frame stays undrawn."""
    import dataclasses

    if isinstance(frame, DeferredFrame):
        return frame.without_segmentation()
    return dataclasses.replace(frame, segmentation=None)


__all__ = ["Capture", "DeferredFrame", "carries_ids", "without_segmentation"]
