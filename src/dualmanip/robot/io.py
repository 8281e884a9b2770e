"""The robot's input/output: proprioception out, joint + gripper commands in.

:class:`Robot` is the interface every backend implements: the simulator's
(:class:`~dualmanip.sim.robot_io.SimRobotIO`) and, for a real arm, one written against its driver (e.g.
the iiwa's FRI and the 2F-140's Modbus interface; ``docs/real-robot.md``). Everything above it is shared.
A backend writes nothing to the actuators unless it is finite and inside the joint limits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from dualmanip.types import FloatArray, Proprioception


@dataclass(frozen=True)
class RobotCommand:
    """Joint position targets (rad) for the 7 arm joints and the commanded pad opening (m, 0–0.14)."""

    q_target_rad: FloatArray
    gripper_opening_m: float


class Robot(Protocol):
    """Proprioception in, joint commands and the gripper out."""

    def proprio(self) -> Proprioception:
        """The measured state now: joints, TCP pose (FK of the measured joints), gripper width."""
        ...

    def apply(self, command: RobotCommand) -> None:
        """Send one control period's command; raises :class:`~dualmanip.errors.InvalidInputError` for a
        non-finite or out-of-limit target (nothing is sent then)."""
        ...

    def hold(self) -> RobotCommand:
        """A command that keeps the arm where it is, the gripper as last commanded."""
        ...
