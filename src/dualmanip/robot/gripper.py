"""Grasp detection from the gripper's own state, as the 2F-140 does it (finger position and motion).

The 2F-140 reports "object detected" when its fingers stop before reaching the commanded position; we do
the same from the measured pad opening and finger speed, so the detector uses proprioception only — no
simulator contacts — and works unchanged on a real gripper.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class GraspState(enum.Enum):
    MOVING = "moving"  # fingers still travelling
    HOLDING = "holding"  # closed on something: stopped short of the commanded opening
    EMPTY = "no object"  # closed all the way: nothing between the pads
    OPEN = "open"  # at rest at an open command


@dataclass(frozen=True)
class GraspDetector:
    # A closed gripper reads below this when nothing is held: about 0 closed on nothing (the simulated
    # 2F-140 reads < 0.01 mm; one count of the real one's position register is 0.55 mm), while a memory
    # module's 1.3 mm board, pinched alone, reads 1.3 mm and is held.
    empty_width_m: float = 0.0008
    still_speed_m_s: float = 0.005
    closed_command_m: float = 0.002  # commands at or below this mean "close"

    def classify(self, *, width_m: float, finger_speed_m_s: float, commanded_opening_m: float) -> GraspState:
        if finger_speed_m_s > self.still_speed_m_s:
            return GraspState.MOVING
        if commanded_opening_m > self.closed_command_m:
            # Commanded to a width: "holding" if stalled clearly short of it while closing.
            return GraspState.HOLDING if width_m > commanded_opening_m + 0.005 else GraspState.OPEN
        return GraspState.EMPTY if width_m < self.empty_width_m else GraspState.HOLDING
