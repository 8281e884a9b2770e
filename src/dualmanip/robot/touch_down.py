"""Touch-down: lower a held object below its planned release until the wrist feels it resting on something.

A plain placement is planned from the in-hand estimate, whose lowest point is the lowest point *seen*: a
standing toy's soles, hidden under its legs, are often a centimetre or two lower than that. Let go there
and the object drops that far, and a tall thing on small feet tips over. So, at the planned release pose,
the place primitive holds still for ``tare_s`` (after ``settle_s`` of it the wrist's reading is averaged: the
load hangs free, and its swing after the descent stopped averages out), then lowers the object straight
down at ``speed_m_s`` until the support takes ``touch_force_n`` of the load off the wrist for
``touch_ticks`` readings in a row (one reading over it is the swing, not the table), or to ``max_below_m``
below the plan, and only then opens the gripper. It is a real cell's guarded move, on the wrist reading
the compliant insertion uses (:mod:`dualmanip.robot.compliance`); the fingers meeting the table first stop
it just the same. Without a wrist reading (``wrench_tcp`` None) the release stays where it was planned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualmanip.robot.compliance import external_force_world
from dualmanip.types import FloatArray


@dataclass(frozen=True)
class TouchDownConfig:
    max_below_m: float = 0.04  # go no further than this below the planned release pose
    speed_m_s: float = 0.02
    touch_force_n: float = 1.5  # load taken off the wrist (tared) that says it rests on something
    touch_ticks: int = 3  # that many readings in a row over it
    settle_s: float = 0.1  # hold at the planned pose: let the swing die down this long, then
    tare_s: float = 0.4  # ... average the wrist's reading until this long after the hold began


class TouchDown:
    """One lowering: feed it the wrist reading every tick (:meth:`feel`); lower towards ``T_world_target``."""

    def __init__(self, config: TouchDownConfig, T_world_release: FloatArray, start_s: float) -> None:
        self.config = config
        self.T_world_target = np.asarray(T_world_release, float).copy()  # straight below by max_below_m
        self.T_world_target[2, 3] -= config.max_below_m
        self.start_s = start_s
        self._sum_z_n, self._count, self._over = 0.0, 0, 0
        self.touched_force_n: float | None = None  # the load the support took when it stopped (None: no touch)

    def taring(self, now_s: float) -> bool:
        return now_s - self.start_s < self.config.tare_s

    def feel(self, wrench_tcp: FloatArray, T_world_tcp: FloatArray, now_s: float) -> bool:
        """True once the support has taken ``touch_force_n`` of the load for ``touch_ticks`` readings."""
        c = self.config
        f_z = float(external_force_world(wrench_tcp, T_world_tcp)[2])  # the flange holds the load up (+z)
        elapsed = now_s - self.start_s
        if elapsed < c.tare_s or self._count == 0:  # taring (none in the window: the first reading after it)
            if elapsed >= min(c.settle_s, c.tare_s):  # past the swing
                self._sum_z_n, self._count = self._sum_z_n + f_z, self._count + 1
            return False
        push = self._sum_z_n / self._count - f_z  # how much of the load the support now takes
        self._over = self._over + 1 if push > c.touch_force_n else 0
        if self._over >= c.touch_ticks:
            self.touched_force_n = push
            return True
        return False


__all__ = ["TouchDown", "TouchDownConfig"]
