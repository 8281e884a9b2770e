"""The place primitive every method shares: transport → descend → release → retreat.

Like :class:`~dualmanip.robot.pick.PickPrimitive` it is a per-tick state machine driven with the latest
release pose ``T_world_tcp`` (a method's constraint solver computes it from the object-in-hand pose and
the task's constraints). ``descend_speed_m_s`` is slow so insertions can seat without jamming.

With ``PlaceConfig.compliance`` set (precision stages: an insertion, a seat) and a robot that reads its
wrist wrench, the last centimetres are a compliant insertion (:mod:`dualmanip.robot.compliance`): the
part is pressed home under force control, searched along the slot when its edge meets the rim, and let go
once the force says it is seated; a blocked insertion backs off and fails with its reason.

With ``PlaceConfig.touch_down`` set (a plain placement) and a wrist reading, the object is lowered from the
release pose until the support takes it (:mod:`dualmanip.robot.touch_down`) before the gripper opens.

The release opens the fingers at a bounded speed (``PlaceConfig.open_speed_m_s``), from the width they
held the object at: a gripper snapping open shoves whatever stands beside its fingers.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from dualmanip.robot.compliance import ComplianceConfig, CompliantInsertion, InsertStatus, external_force_world
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.robot.motion import CartesianServo, ServoLimits
from dualmanip.robot.spec import ROBOTIQ_2F140
from dualmanip.robot.touch_down import TouchDown, TouchDownConfig
from dualmanip.types import FloatArray, Proprioception

GENTLE_OPEN_SPEED_M_S = 0.2  # a release's opening rate that leaves a toy standing (the 2F-140: up to 0.25)


class PlacePhase(enum.Enum):
    TRANSPORT = "transport"
    DESCEND = "descend"
    LOWER = "lower"
    INSERT = "insert"
    BACK_OFF = "back off"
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
    insert_timeout_s: float = 20.0  # a compliant insertion's search may take longer than a plain descent
    open_width_m: float = ROBOTIQ_2F140.stroke_m
    compliance: ComplianceConfig | None = None  # None: the release pose is reached by position alone
    back_off_m: float = 0.01  # a blocked insertion lifts the part this far before it fails
    touch_down: TouchDownConfig | None = None  # None: released at the planned pose
    # The release opens the fingers at this rate (their width, m/s; e.g. GENTLE_OPEN_SPEED_M_S): a finger
    # snapping open shoves what stands beside it (a toy's arm beside its torso) and can fling a light
    # object. None: the command jumps to open at once.
    open_speed_m_s: float | None = None


class PlacePrimitive:
    def __init__(self, kinematics: ArmKinematics, config: PlaceConfig = PlaceConfig()) -> None:
        self.kin, self.config = kinematics, config
        self.transport = CartesianServo(kinematics)
        self.descend = CartesianServo(kinematics, ServoLimits(max_linear_speed_m_s=config.descend_speed_m_s))
        td = config.touch_down
        self.lower = CartesianServo(kinematics, ServoLimits(max_linear_speed_m_s=td.speed_m_s)) if td else None
        self.touch: TouchDown | None = None
        self.lowered_m = 0.0  # how far below the planned release the touch-down let go (commanded, m)
        self._grip_width_m: float | None = None  # the fingers' width when the release began
        self.phase = PlacePhase.TRANSPORT
        self.failure_reason = ""
        self.T_world_release: FloatArray | None = None
        self._q_cmd: FloatArray | None = None
        self._t_phase = 0.0
        self._t_commanded: float | None = None  # when the descent's command first reached the release pose
        self._T_retreat: FloatArray | None = None
        self.insertion: CompliantInsertion | None = None
        self._bias_world_n: FloatArray | None = None  # the wrist's force reading tared during the descent
        self._tare_s = 0.0
        self._touched = False  # something was felt during the descent: the tare stays as it was

    @property
    def finished(self) -> bool:
        return self.phase in (PlacePhase.DONE, PlacePhase.FAILED)

    def reset(self, T_world_release: FloatArray, proprio: Proprioception, q_cmd: FloatArray | None = None) -> None:
        self.phase, self.failure_reason = PlacePhase.TRANSPORT, ""
        self._t_commanded = None
        self.insertion, self._bias_world_n, self._tare_s, self._touched = None, None, 0.0, False
        self.touch, self.lowered_m, self._grip_width_m = None, 0.0, None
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
        timed = (
            PlacePhase.TRANSPORT,
            PlacePhase.DESCEND,
            PlacePhase.LOWER,
            PlacePhase.INSERT,
            PlacePhase.BACK_OFF,
            PlacePhase.RETREAT,
        )
        limit_s = c.insert_timeout_s if self.phase is PlacePhase.INSERT else c.phase_timeout_s
        if self.phase in timed and elapsed > limit_s:
            self._enter(PlacePhase.FAILED, now, f"{self.phase.value} did not converge in {limit_s:.0f} s")
        if self.phase is PlacePhase.TRANSPORT:
            above = self.T_world_release.copy()
            above[2, 3] += c.clearance_m
            self._q_cmd, pe, re = self.transport.step(self._q_cmd, above, dt_s)
            if pe < c.transport_tol_m and re < c.transport_tol_rad:
                self._enter(PlacePhase.DESCEND, now)
        elif self.phase is PlacePhase.DESCEND:
            if self._engage_compliance(proprio, dt_s):
                return self.step(proprio, dt_s)
            self._q_cmd, pe, re = self.descend.step(self._q_cmd, self.T_world_release, dt_s)
            if pe < c.release_tol_m and re < c.release_tol_rad:
                self._t_commanded = now if self._t_commanded is None else self._t_commanded
                measured = float(np.linalg.norm(proprio.T_world_tcp[:3, 3] - self.T_world_release[:3, 3]))
                if measured < c.settle_tol_m or now - self._t_commanded > c.settle_timeout_s:
                    if c.touch_down is not None and proprio.wrench_tcp is not None:
                        self.touch = TouchDown(c.touch_down, self.T_world_release, now)
                        self._enter(PlacePhase.LOWER, now)
                    else:
                        self._enter(PlacePhase.RELEASE, now)
        elif self.phase is PlacePhase.LOWER:
            assert self.touch is not None and self.lower is not None and proprio.wrench_tcp is not None
            felt = self.touch.feel(proprio.wrench_tcp, proprio.T_world_tcp, now)
            if not felt and not self.touch.taring(now):
                self._q_cmd, pe, _ = self.lower.step(self._q_cmd, self.touch.T_world_target, dt_s)
                felt = pe < c.release_tol_m  # nothing felt down to the limit: let go there
            if felt:  # let go where it was commanded when the touch was felt
                self.lowered_m = float(self.T_world_release[2, 3] - self.kin.fk(self._q_cmd)[2, 3])
                self._enter(PlacePhase.RELEASE, now)
        elif self.phase is PlacePhase.INSERT:
            assert self.insertion is not None and proprio.wrench_tcp is not None
            T_target = self.insertion.step(proprio.wrench_tcp, proprio.T_world_tcp, now, dt_s)
            self._q_cmd, _, _ = self.descend.step(self._q_cmd, T_target, dt_s)
            if self.insertion.status is InsertStatus.SEATED:
                self._enter(PlacePhase.RELEASE, now)
            elif self.insertion.status is InsertStatus.BLOCKED:
                self._T_retreat = self.kin.fk(self._q_cmd)
                self._T_retreat[2, 3] += c.back_off_m
                self._enter(PlacePhase.BACK_OFF, now)
        elif self.phase is PlacePhase.BACK_OFF:
            assert self._T_retreat is not None and self.insertion is not None
            self._q_cmd, pe, _ = self.descend.step(self._q_cmd, self._T_retreat, dt_s)
            if pe < 0.001:
                self._enter(PlacePhase.FAILED, now, self.insertion.reason)
        elif self.phase is PlacePhase.RELEASE:
            width = self._release_width(proprio, elapsed)
            if elapsed > c.release_s:
                self._T_retreat = self.kin.fk(self._q_cmd)
                self._T_retreat[:3, 3] -= c.retreat_m * self._T_retreat[:3, 2]  # back out along the approach
                self._enter(PlacePhase.RETREAT, now)
        elif self.phase is PlacePhase.RETREAT:
            width = self._release_width(proprio, c.release_s + elapsed)
            assert self._T_retreat is not None
            self._q_cmd, pe, _ = self.transport.step(self._q_cmd, self._T_retreat, dt_s)
            if pe < 0.01:
                self._enter(PlacePhase.DONE, now)
        else:
            width = c.open_width_m
        return RobotCommand(self._q_cmd.copy(), width)

    def _release_width(self, proprio: Proprioception, since_s: float) -> float:
        """The fingers' opening ``since_s`` into the release (see ``PlaceConfig.open_speed_m_s``)."""
        c = self.config
        if c.open_speed_m_s is None:
            return c.open_width_m
        if self._grip_width_m is None:
            self._grip_width_m = proprio.gripper_width_m
        return min(c.open_width_m, self._grip_width_m + c.open_speed_m_s * since_s)

    def _engage_compliance(self, proprio: Proprioception, dt_s: float) -> bool:
        """During the descent: tare the wrist reading while the part hangs free; True once the descent has
        turned into a compliant insertion (within ``engage_above_m`` of the planned seat). A touch higher up
        stops the tare (it would take the contact for the load) and is pushed through by position, as
        without compliance."""
        comp = self.config.compliance
        if comp is None or proprio.wrench_tcp is None:
            return False
        assert self.T_world_release is not None and self._q_cmd is not None
        f = external_force_world(proprio.wrench_tcp, proprio.T_world_tcp)
        above = proprio.T_world_tcp[2, 3] - self.T_world_release[2, 3]
        bias, self._tare_s = self._bias_world_n, self._tare_s + dt_s
        if bias is None:
            self._bias_world_n = f
            return False
        tared = self._tare_s >= 2.0 * comp.tare_time_constant_s  # past the descent's start
        self._touched = self._touched or (tared and float(np.linalg.norm(f - bias)) > 2.0 * comp.contact_force_n)
        if above > comp.engage_above_m + comp.tare_margin_m and not self._touched:
            # Well clear of anything, and nothing felt: tare (an average over tare_time_constant_s).
            self._bias_world_n = bias + min(1.0, dt_s / min(self._tare_s, comp.tare_time_constant_s)) * (f - bias)
            return False
        if above > comp.engage_above_m:  # above the slot a touch (a bracket in its window) is pushed through
            return False
        T_cmd = self.kin.fk(self._q_cmd)
        self.insertion = CompliantInsertion(comp, self.T_world_release, T_cmd, bias, proprio.time_s)
        self._enter(PlacePhase.INSERT, proprio.time_s)
        return True

    @property
    def q_cmd(self) -> FloatArray | None:
        return self._q_cmd
