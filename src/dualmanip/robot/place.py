"""The place primitive every method shares: transport → descend → release → retreat.

Like :class:`~dualmanip.robot.pick.PickPrimitive` it is a per-tick state machine driven with the latest
release pose ``T_world_tcp`` (a method's constraint solver computes it from the object-in-hand pose and
the task's constraints). ``descend_speed_m_s`` is slow so insertions can seat without jamming.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.robot.motion import CartesianServo, ServoLimits
from dualmanip.robot.spec import ROBOTIQ_2F140
from dualmanip.types import FloatArray, Proprioception


class PlacePhase(enum.Enum):
    TRANSPORT = "transport"
    DESCEND = "descend"
    RELEASE = "release"
    RETREAT = "retreat"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class PlaceConfig:
    clearance_m: float = 0.12  # transport to this height above the release pose first
    transport_tol_m: float = 0.01
    transport_tol_rad: float = np.deg2rad(3.0)
    # The descent ends when the commanded TCP is within these of the release pose and the measured TCP
    # within settle_tol_m of it (or settle_timeout_s after the command got there): an insertion's
    # clearance is a millimetre or two, so the release may not be a servo step short of it.
    release_tol_m: float = 0.001
    release_tol_rad: float = np.deg2rad(0.5)
    settle_tol_m: float = 0.0015
    settle_timeout_s: float = 1.0
    descend_speed_m_s: float = 0.06
    release_s: float = 0.6
    retreat_m: float = 0.12
    phase_timeout_s: float = 12.0
    open_width_m: float = ROBOTIQ_2F140.stroke_m


class PlacePrimitive:
    def __init__(self, kinematics: ArmKinematics, config: PlaceConfig = PlaceConfig()) -> None:
        self.kin, self.config = kinematics, config
        self.transport = CartesianServo(kinematics)
        self.descend = CartesianServo(kinematics, ServoLimits(max_linear_speed_m_s=config.descend_speed_m_s))
        self.phase = PlacePhase.TRANSPORT
        self.failure_reason = ""
        self.T_world_release: FloatArray | None = None
        self._q_cmd: FloatArray | None = None
        self._t_phase = 0.0
        self._t_commanded: float | None = None  # when the descent's command first reached the release pose
        self._T_retreat: FloatArray | None = None

    @property
    def finished(self) -> bool:
        return self.phase in (PlacePhase.DONE, PlacePhase.FAILED)

    def reset(self, T_world_release: FloatArray, proprio: Proprioception, q_cmd: FloatArray | None = None) -> None:
        self.phase, self.failure_reason = PlacePhase.TRANSPORT, ""
        self._t_commanded = None
        self.T_world_release = np.asarray(T_world_release, float).copy()
        self._q_cmd = (proprio.q_rad if q_cmd is None else q_cmd).copy()
        self._t_phase = proprio.time_s

    def update_release(self, T_world_release: FloatArray) -> None:
        if self.phase in (PlacePhase.TRANSPORT, PlacePhase.DESCEND):
            self.T_world_release = np.asarray(T_world_release, float).copy()

    def _enter(self, phase: PlacePhase, now: float, reason: str = "") -> None:
        self.phase, self._t_phase = phase, now
        if reason:
            self.failure_reason = reason

    def step(self, proprio: Proprioception, dt_s: float) -> RobotCommand:
        assert self.T_world_release is not None and self._q_cmd is not None, "call reset() first"
        c, now = self.config, proprio.time_s
        elapsed = now - self._t_phase
        width = 0.0
        if self.phase in (PlacePhase.TRANSPORT, PlacePhase.DESCEND, PlacePhase.RETREAT) and elapsed > c.phase_timeout_s:
            self._enter(PlacePhase.FAILED, now, f"{self.phase.value} did not converge in {c.phase_timeout_s:.0f} s")
        if self.phase is PlacePhase.TRANSPORT:
            above = self.T_world_release.copy()
            above[2, 3] += c.clearance_m
            self._q_cmd, pe, re = self.transport.step(self._q_cmd, above, dt_s)
            if pe < c.transport_tol_m and re < c.transport_tol_rad:
                self._enter(PlacePhase.DESCEND, now)
        elif self.phase is PlacePhase.DESCEND:
            self._q_cmd, pe, re = self.descend.step(self._q_cmd, self.T_world_release, dt_s)
            if pe < c.release_tol_m and re < c.release_tol_rad:
                self._t_commanded = now if self._t_commanded is None else self._t_commanded
                measured = float(np.linalg.norm(proprio.T_world_tcp[:3, 3] - self.T_world_release[:3, 3]))
                if measured < c.settle_tol_m or now - self._t_commanded > c.settle_timeout_s:
                    self._enter(PlacePhase.RELEASE, now)
        elif self.phase is PlacePhase.RELEASE:
            width = c.open_width_m
            if elapsed > c.release_s:
                self._T_retreat = self.kin.fk(self._q_cmd)
                self._T_retreat[:3, 3] -= c.retreat_m * self._T_retreat[:3, 2]  # back out along the approach
                self._enter(PlacePhase.RETREAT, now)
        elif self.phase is PlacePhase.RETREAT:
            width = c.open_width_m
            assert self._T_retreat is not None
            self._q_cmd, pe, _ = self.transport.step(self._q_cmd, self._T_retreat, dt_s)
            if pe < 0.01:
                self._enter(PlacePhase.DONE, now)
        else:
            width = c.open_width_m
        return RobotCommand(self._q_cmd.copy(), width)

    @property
    def q_cmd(self) -> FloatArray | None:
        return self._q_cmd
