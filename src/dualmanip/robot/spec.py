"""Public kinematic and dynamic facts of the KUKA LBR iiwa 14 R820 and the Robotiq 2F-140.

Sources: KUKA's LBR iiwa 14 R820 data sheet (link offsets, axis ranges and speeds, torque limits) and the
Robotiq 2F-140 product sheet (stroke, finger pad, grip force). Where a data sheet gives no figure (link
inertia, finger link thickness) the values are plausible approximations, marked as such.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DEG = math.pi / 180.0


@dataclass(frozen=True)
class IiwaSpec:
    """iiwa 14 R820. Offsets in metres, limits in radians and radians per second."""

    # Vertical distances at the zero configuration (the data sheet's 360 / 420 / 400 / 126 mm).
    base_to_j2_m: float = 0.36
    j2_to_j4_m: float = 0.42
    j4_to_j6_m: float = 0.40
    j6_to_flange_m: float = 0.126
    # Where the axial joints J1, J3, J5, J7 sit along those segments (as in KUKA's CAD; kinematically free).
    j1_height_m: float = 0.1575
    j3_offset_m: float = 0.2045
    j5_offset_m: float = 0.1845
    j7_offset_m: float = 0.081
    q_limits_rad: tuple[float, ...] = tuple(d * DEG for d in (170, 120, 170, 120, 170, 120, 175))
    dq_limits_rad_s: tuple[float, ...] = tuple(d * DEG for d in (85, 85, 100, 75, 130, 135, 135))
    torque_limits_nm: tuple[float, ...] = (320, 320, 176, 176, 110, 40, 40)
    # Link masses (kg) from KUKA's published model; inertias are approximations.
    link_masses_kg: tuple[float, ...] = (4.0, 4.0, 3.0, 2.7, 1.7, 1.8, 0.3)

    @property
    def n_joints(self) -> int:
        return 7

    @property
    def q_lower(self) -> np.ndarray:
        return -np.asarray(self.q_limits_rad)

    @property
    def q_upper(self) -> np.ndarray:
        return np.asarray(self.q_limits_rad)

    @property
    def reach_m(self) -> float:
        """Distance from the J2 (shoulder) centre to the flange when stretched."""
        return self.j2_to_j4_m + self.j4_to_j6_m + self.j6_to_flange_m


@dataclass(frozen=True)
class GripperSpec:
    """Robotiq 2F-140-sized parallel gripper, modelled as two pads on prismatic joints."""

    stroke_m: float = 0.140  # 0-140 mm opening between the pads
    pad_width_m: float = 0.027  # across the finger (x of the TCP frame)
    pad_length_m: float = 0.038  # along the approach (z of the TCP frame)
    pad_thickness_m: float = 0.008
    finger_thickness_m: float = 0.012  # approximation: finger link behind the pad
    finger_length_m: float = 0.125  # housing bottom to finger tip
    housing_height_m: float = 0.095  # flange to housing bottom (coupling + body)
    housing_half_extent_m: tuple[float, float] = (0.035, 0.075)  # x, y half sizes
    tcp_offset_m: float = 0.20  # flange to TCP (centre of the pads)
    grip_force_n: float = 60.0  # per finger; the 2F-140 ranges 10-125 N
    max_grip_force_n: float = 125.0
    finger_speed_m_s: float = 0.1  # closing speed of each pad (2F-140: 30-250 mm/s)

    @property
    def max_half_opening_m(self) -> float:
        return self.stroke_m / 2.0


IIWA14 = IiwaSpec()
ROBOTIQ_2F140 = GripperSpec()

# The ready posture (rad): the arm up and back, both cameras seeing the table; plans are made from here.
Q_HOME_RAD = (0.0, 0.55, 0.0, -1.35, 0.0, 1.24, 0.0)
