"""What a cell has, by name: its two cameras. A method names a camera by these; a real cell's calibration
file maps them to its devices."""

from __future__ import annotations

from dualmanip.robot.mjcf import WRIST_CAMERA

FIXED_CAMERA = "fixed"  # on a pole opposite the robot, looking down at the table
CAMERAS = (WRIST_CAMERA, FIXED_CAMERA)

__all__ = ["CAMERAS", "FIXED_CAMERA", "WRIST_CAMERA"]
