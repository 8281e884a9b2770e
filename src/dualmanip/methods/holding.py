"""Keeping track of the object after the grasp: is it still in the hand during the lift and the carry?

Every method's placement runs under a :class:`HoldMonitor`; a loss ends the placement early, and the
interaction loop recovers by backing off and re-planning (within its re-plan budget), instead of carrying
an empty gripper to the target and opening it there. Two signs, both what a real cell has:

* **the fingers** (proprioception, as the 2F-140's own object detection): closed all the way
  (:class:`~dualmanip.robot.gripper.GraspDetector` says EMPTY) and still, for ``empty_s``;
* **the cameras**: the object is clearly seen (at least ``seen_points`` points of its mask), yet none of
  them lies within ``away_m`` of the TCP, on ``away_frames`` frames in a row — it lies somewhere else.
  (A held object is often hidden between the fingers, so few points near the TCP alone is not a loss.)
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from dualmanip.methods.perception import object_view
from dualmanip.robot.gripper import GraspDetector, GraspState
from dualmanip.robot.io import RobotCommand
from dualmanip.types import Observation

T = TypeVar("T")


@dataclass(frozen=True)
class HoldConfig:
    empty_s: float = 0.1  # the fingers read EMPTY this long: the object is gone
    seen_points: int = 64  # the cameras see the object clearly: at least this many points of its mask …
    away_m: float = 0.15  # … and none of them this close to the TCP (a dropped object lies on the table) …
    away_frames: int = 3  # … on this many frames in a row


class HoldMonitor:
    """Call :meth:`check` with every observation while the object should be in the hand."""

    def __init__(
        self,
        segmenter: object,
        object_prompt: str,
        *,
        config: HoldConfig = HoldConfig(),
        detector: GraspDetector = GraspDetector(),
    ) -> None:
        self.segmenter, self.prompt, self.config, self.detector = segmenter, object_prompt, config, detector
        self._prev: tuple[float, float] | None = None  # (time, width) of the last observation
        self._empty_since_s: float | None = None
        self._away = 0
        self._last_frame_s = -np.inf

    def check(self, obs: Observation) -> str | None:
        """The reason the object is lost, or None while it is held."""
        if obs.proprio is None:
            return None
        c, t, w = self.config, obs.time_s, obs.proprio.gripper_width_m
        speed = 0.0 if self._prev is None or t <= self._prev[0] else abs(w - self._prev[1]) / (t - self._prev[0])
        self._prev = (t, w)
        state = self.detector.classify(width_m=w, finger_speed_m_s=speed, commanded_opening_m=0.0)
        if state is GraspState.EMPTY:
            self._empty_since_s = t if self._empty_since_s is None else self._empty_since_s
            if t - self._empty_since_s >= c.empty_s - 1e-9:
                return f"the gripper closed on nothing ({1e3 * w:.1f} mm open)"
        else:
            self._empty_since_s = None
        frame_s = max((f.time_s for f in obs.frames.values()), default=-np.inf)
        if frame_s > self._last_frame_s:
            self._last_frame_s = frame_s
            pts = object_view(obs.frames, self.segmenter, self.prompt, None, colour=False).points_m
            tcp = obs.proprio.T_world_tcp[:3, 3]
            away = len(pts) >= c.seen_points and float(np.min(np.linalg.norm(pts - tcp, axis=1))) > c.away_m
            self._away = self._away + 1 if away else 0
            if self._away >= c.away_frames:
                return f"the cameras see the object {100 * np.min(np.linalg.norm(pts - tcp, axis=1)):.0f} cm from the gripper"
        return None


class ObjectLost(Exception):
    """Raised out of :func:`watched` when the monitor says the object is gone."""

    def __init__(self, reason: str, obs: Observation) -> None:
        super().__init__(reason)
        self.reason, self.obs = reason, obs


def watched(
    gen: Generator[RobotCommand | None, Observation, T], check: Callable[[Observation], str | None]
) -> Generator[RobotCommand | None, Observation, T]:
    """Run a command generator, checking every observation it is sent; raises :class:`ObjectLost` on a loss."""
    try:
        cmd = next(gen)
        while True:
            obs = yield cmd
            why = check(obs)
            if why is not None:
                gen.close()
                raise ObjectLost(why, obs)
            cmd = gen.send(obs)
    except StopIteration as stop:
        return stop.value
