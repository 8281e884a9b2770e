"""The robot's input/output: proprioception out, joint + gripper commands in.

:class:`SimRobotIO` is the simulator backend. A real-robot backend (e.g. through the iiwa's FRI and the
2F-140's Modbus interface) would implement the same two methods; everything above it is shared.
Nothing is written to the actuators unless it is finite and inside the joint limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualmanip.errors import InvalidInputError, require_finite
from dualmanip.geometry import make_T
from dualmanip.robot import mjcf as robot_mjcf
from dualmanip.robot.spec import ROBOTIQ_2F140
from dualmanip.sim.simulation import Simulation
from dualmanip.types import FloatArray, Proprioception


@dataclass(frozen=True)
class RobotCommand:
    """Joint position targets (rad) for the 7 arm joints and the commanded pad opening (m, 0–0.14)."""

    q_target_rad: FloatArray
    gripper_opening_m: float


class SimRobotIO:
    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        m = sim.model
        jid = [sim.id("joint", n) for n in robot_mjcf.ARM_JOINTS]
        fid = [sim.id("joint", n) for n in robot_mjcf.FINGER_JOINTS]
        self.q_adr = np.array([m.jnt_qposadr[j] for j in jid])
        self.dq_adr = np.array([m.jnt_dofadr[j] for j in jid])
        self.finger_q_adr = np.array([m.jnt_qposadr[j] for j in fid])
        self.finger_dq_adr = np.array([m.jnt_dofadr[j] for j in fid])
        self.arm_act = np.array([sim.id("actuator", n) for n in robot_mjcf.ARM_ACTUATORS])
        self.finger_act = np.array([sim.id("actuator", n) for n in robot_mjcf.FINGER_ACTUATORS])
        self.q_lower = m.jnt_range[jid, 0].copy()
        self.q_upper = m.jnt_range[jid, 1].copy()
        self.tcp_site = sim.id("site", robot_mjcf.TCP_SITE)
        self.last_command: RobotCommand | None = None

    def proprio(self) -> Proprioception:
        d = self.sim.data
        T = make_T(d.site_xmat[self.tcp_site].reshape(3, 3).copy(), d.site_xpos[self.tcp_site].copy())
        return Proprioception(
            time_s=float(d.time),
            q_rad=d.qpos[self.q_adr].copy(),
            dq_rad_s=d.qvel[self.dq_adr].copy(),
            T_world_tcp=T,
            gripper_width_m=float(np.sum(d.qpos[self.finger_q_adr])),
        )

    def finger_speed_m_s(self) -> float:
        return float(np.sum(np.abs(self.sim.data.qvel[self.finger_dq_adr])))

    def apply(self, command: RobotCommand) -> None:
        """Write a validated command to the actuators; raises :class:`InvalidInputError` otherwise."""
        q = np.asarray(command.q_target_rad, dtype=float)
        if q.shape != (7,):
            raise InvalidInputError(f"q_target_rad must have shape (7,), got {q.shape}.")
        require_finite("q_target_rad", q)
        require_finite("gripper_opening_m", command.gripper_opening_m)
        if np.any(q < self.q_lower - 1e-9) or np.any(q > self.q_upper + 1e-9):
            raise InvalidInputError(f"joint target outside the limits: {np.round(q, 3).tolist()}")
        width = float(np.clip(command.gripper_opening_m, 0.0, ROBOTIQ_2F140.stroke_m))
        self.sim.data.ctrl[self.arm_act] = q
        self.sim.data.ctrl[self.finger_act] = width / 2.0
        self.last_command = command

    def hold(self) -> RobotCommand:
        """A command that keeps the arm where it is now with the gripper as commanded last."""
        p = self.proprio()
        width = self.last_command.gripper_opening_m if self.last_command else ROBOTIQ_2F140.stroke_m
        return RobotCommand(np.clip(p.q_rad, self.q_lower, self.q_upper), width)
