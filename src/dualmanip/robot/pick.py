"""The pick primitive every method shares: pre-grasp → approach → close → lift.

It is a per-tick state machine: each control tick it takes the latest grasp pose (which a method may
keep updating while the arm moves — that is how geometric adaptation reaches the robot) and returns one
:class:`~dualmanip.robot.io.RobotCommand`. Once the gripper closes the grasp is frozen: adapting after
contact would drag the object.

Grasp pose convention: ``T_world_grasp`` is the desired TCP pose (z = approach into the object, y = the
closing axis, origin at the pad centre).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from dualmanip.robot.gripper import GraspDetector, GraspState
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.robot.motion import CartesianServo, ServoLimits
from dualmanip.robot.spec import ROBOTIQ_2F140
from dualmanip.types import FloatArray, Proprioception


class PickPhase(enum.Enum):
    PREGRASP = "pregrasp"
    APPROACH = "approach"
    CLOSE = "close"
    LIFT = "lift"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class PickConfig:
    pregrasp_offset_m: float = 0.12  # back off along -approach before the final straight approach
    lift_height_m: float = 0.15
    pregrasp_tol_m: float = 0.01
    pregrasp_tol_rad: float = np.deg2rad(3.0)
    grasp_tol_m: float = 0.003
    grasp_tol_rad: float = np.deg2rad(2.0)
    lift_tol_m: float = 0.01
    open_width_m: float = ROBOTIQ_2F140.stroke_m
    close_settle_s: float = 0.25  # minimum time closing before the detector is trusted
    close_timeout_s: float = 2.0
    phase_timeout_s: float = 10.0
    approach_speed_m_s: float = 0.12
    reapproach_offset_m: float = 0.02  # grasp moved this far off the approach line → back to pre-grasp


def offset_along_approach(T_world_grasp: FloatArray, distance_m: float) -> FloatArray:
    """The grasp pose moved ``distance_m`` back along its approach axis (-z of the TCP)."""
    T = T_world_grasp.copy()
    T[:3, 3] -= distance_m * T[:3, 2]
    return T


class PickPrimitive:
    def __init__(
        self, kinematics: ArmKinematics, config: PickConfig = PickConfig(), detector: GraspDetector = GraspDetector()
    ) -> None:
        self.kin = kinematics
        self.config = config
        self.detector = detector
        self.fast_servo = CartesianServo(kinematics)
        self.slow_servo = CartesianServo(kinematics, ServoLimits(max_linear_speed_m_s=config.approach_speed_m_s))
        self.phase = PickPhase.PREGRASP
        self.failure_reason = ""
        self.T_world_grasp: FloatArray | None = None
        self._q_cmd: FloatArray | None = None
        self._phase_start_s = 0.0
        self._T_lift: FloatArray | None = None

    def reset(self, T_world_grasp: FloatArray, proprio: Proprioception) -> None:
        self.phase = PickPhase.PREGRASP
        self.failure_reason = ""
        self.T_world_grasp = np.asarray(T_world_grasp, float).copy()
        self._q_cmd = proprio.q_rad.copy()
        self._phase_start_s = proprio.time_s
        self._T_lift = None

    @property
    def finished(self) -> bool:
        return self.phase in (PickPhase.DONE, PickPhase.FAILED)

    @property
    def q_cmd(self) -> FloatArray | None:
        """The last joint target commanded (hand it to the next primitive for a smooth hand-over)."""
        return self._q_cmd

    def update_grasp(self, T_world_grasp: FloatArray) -> None:
        """Adopt an adapted grasp pose; ignored once the gripper has started closing."""
        if self.phase in (PickPhase.PREGRASP, PickPhase.APPROACH):
            self.T_world_grasp = np.asarray(T_world_grasp, float).copy()

    def _enter(self, phase: PickPhase, now_s: float, reason: str = "") -> None:
        self.phase, self._phase_start_s = phase, now_s
        if reason:
            self.failure_reason = reason

    def step(self, proprio: Proprioception, finger_speed_m_s: float, dt_s: float) -> RobotCommand:
        assert self.T_world_grasp is not None and self._q_cmd is not None, "call reset() first"
        c, now = self.config, proprio.time_s
        elapsed = now - self._phase_start_s
        width = c.open_width_m
        if self.phase in (PickPhase.PREGRASP, PickPhase.APPROACH, PickPhase.LIFT) and elapsed > c.phase_timeout_s:
            self._enter(PickPhase.FAILED, now, f"{self.phase.value} did not converge in {c.phase_timeout_s:.0f} s")
        if self.phase is PickPhase.PREGRASP:
            target = offset_along_approach(self.T_world_grasp, c.pregrasp_offset_m)
            self._q_cmd, pe, re = self.fast_servo.step(self._q_cmd, target, dt_s)
            if pe < c.pregrasp_tol_m and re < c.pregrasp_tol_rad:
                self._enter(PickPhase.APPROACH, now)
        elif self.phase is PickPhase.APPROACH:
            # If the grasp moved off the line we are descending along, back out to the new pre-grasp
            # rather than sweeping the open fingers sideways through the object.
            d = self.kin.fk(self._q_cmd)[:3, 3] - self.T_world_grasp[:3, 3]
            axis = self.T_world_grasp[:3, 2]
            if float(np.linalg.norm(d - (d @ axis) * axis)) > c.reapproach_offset_m:
                self._enter(PickPhase.PREGRASP, now)
                return RobotCommand(self._q_cmd.copy(), width)
            self._q_cmd, pe, re = self.slow_servo.step(self._q_cmd, self.T_world_grasp, dt_s)
            tcp_err = float(np.linalg.norm(proprio.T_world_tcp[:3, 3] - self.T_world_grasp[:3, 3]))
            if pe < c.grasp_tol_m and re < c.grasp_tol_rad and tcp_err < 2 * c.grasp_tol_m:
                self._enter(PickPhase.CLOSE, now)
        elif self.phase is PickPhase.CLOSE:
            width = 0.0
            state = self.detector.classify(
                width_m=proprio.gripper_width_m, finger_speed_m_s=finger_speed_m_s, commanded_opening_m=0.0
            )
            if elapsed > c.close_settle_s and state is GraspState.HOLDING:
                self._T_lift = self.kin.fk(self._q_cmd)
                self._T_lift[2, 3] += c.lift_height_m
                self._enter(PickPhase.LIFT, now)
            elif elapsed > c.close_settle_s and state is GraspState.EMPTY:
                self._enter(PickPhase.FAILED, now, "gripper closed on nothing")
            elif elapsed > c.close_timeout_s:
                self._enter(PickPhase.FAILED, now, "gripper did not settle while closing")
        elif self.phase is PickPhase.LIFT:
            width = 0.0
            assert self._T_lift is not None
            self._q_cmd, pe, _ = self.slow_servo.step(self._q_cmd, self._T_lift, dt_s)
            state = self.detector.classify(
                width_m=proprio.gripper_width_m, finger_speed_m_s=finger_speed_m_s, commanded_opening_m=0.0
            )
            if state is GraspState.EMPTY:
                self._enter(PickPhase.FAILED, now, "object slipped out of the gripper during the lift")
            elif float(np.linalg.norm(proprio.T_world_tcp[:3, 3] - self._T_lift[:3, 3])) < c.lift_tol_m:
                self._enter(PickPhase.DONE, now)
        else:  # DONE / FAILED: hold, keep the fingers as they are
            width = 0.0 if self.phase is PickPhase.DONE else c.open_width_m
        return RobotCommand(self._q_cmd.copy(), width)
