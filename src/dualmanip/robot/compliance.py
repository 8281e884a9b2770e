"""Compliant insertion: the last centimetres of a precision placement, steered by the wrist's force reading.

A real cell seats a part with compliance, not by placing it open-loop to the millimetre. This is an
admittance law on the position-controlled arm: each control tick the commanded TCP pose moves by a
velocity computed from the measured external force, so the arm behaves like a soft spring along the
insertion and sideways while its joint servos stay stiff.

* **Press.** Down at ``insert_speed_m_s`` while nothing resists; once something does, the axial speed
  falls with the force and turns to a back-off above ``push_force_n``: the axial force settles at the
  push force and never passes ``force_limit_n`` by the arm's own doing. A sideways force (a chamfer, a
  slot's wall) moves the TCP along it, within ``max_lateral_m``: the part slides into the opening.
* **Seated** when the push force has held for ``seat_hold_s`` within ``seat_window_m`` of the planned
  seat (or deeper), or when nothing resisted down to ``overtravel_m`` below it, or when a search from a
  stop less than ``seat_accept_m`` above it found no way deeper (the plan's depth was off, not the part).
* **Search.** When the part stalls against resistance *above* that window (its edge on the slot's rim),
  it is moved, still pressed, through a pattern of offsets along the gripper's x axis (the edge of a part
  pinched across its thickness, so along the slot) and then across it; the search ends when the part
  drops by ``progress_m``. A pattern that finds nothing is a blocked insertion: the caller backs off.

The force is the wrist's reading tared while the part hung free above the target (so the gripper's and
the part's weight drop out), turned into the world frame: ``F_ext`` is what the world pushes on the load.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from dualmanip.types import FloatArray


@dataclass(frozen=True)
class ComplianceConfig:
    engage_above_m: float = 0.02  # the descent turns compliant this far above the planned seat
    insert_speed_m_s: float = 0.015
    push_force_n: float = 10.0  # the axial force the admittance settles at against resistance
    contact_force_n: float = 2.0  # below this nothing resists: no sideways compliance, no stall
    seat_force_n: float = 6.0  # an axial force held this long within the seat window says "seated"
    seat_hold_s: float = 0.15
    seat_window_m: float = 0.0015  # a stop within this of the planned seat (or deeper) is the seat
    seat_accept_m: float = 0.0045  # a stop up to this far above it is the seat too once the search found no way deeper
    overtravel_m: float = 0.006  # how far below the planned seat the part may go looking for it
    force_limit_n: float = 25.0
    lateral_admittance_m_per_n_s: float = 0.002  # sideways speed per newton of sideways force
    max_lateral_m: float = 0.005  # the sideways give, around the search's current offset
    stall_s: float = 0.3  # pressed this long without progress above the window: search
    progress_m: float = 0.0015  # a drop this deep during the search: found
    search_along_m: tuple[float, ...] = (0.001, -0.001, 0.002, -0.002, 0.003, -0.003, 0.004, -0.004)
    search_across_m: tuple[float, ...] = (0.001, -0.001, 0.002, -0.002)
    search_speed_m_s: float = 0.02
    search_lift_m: float = 0.0015  # each probe lifts the part this far above where it stalled first
    unload_force_n: float = 1.0  # after the seat, ease off to below this before the gripper opens
    tare_time_constant_s: float = 0.1
    tare_margin_m: float = 0.02  # the tare is taken above engage_above_m + this


class InsertStatus(enum.Enum):
    PRESSING = "pressing"
    SEARCHING = "searching"
    UNLOADING = "unloading"
    SEATED = "seated"
    BLOCKED = "blocked"


def external_force_world(wrench_tcp: FloatArray, T_world_tcp: FloatArray) -> FloatArray:
    """The wrist's raw force reading turned into the world frame (what the flange holds the load with)."""
    return T_world_tcp[:3, :3] @ np.asarray(wrench_tcp, float)[:3]


class CompliantInsertion:
    """One insertion from the moment the descent turns compliant; ``step`` once per control tick."""

    def __init__(
        self,
        config: ComplianceConfig,
        T_world_release: FloatArray,
        T_world_cmd: FloatArray,
        bias_world_n: FloatArray,
        now_s: float,
    ) -> None:
        self.config = config
        self.z_seat_m = float(T_world_release[2, 3])
        self._T = np.asarray(T_world_cmd, float).copy()
        self._T[:3, :3] = T_world_release[:3, :3]
        self._xy_home = T_world_release[:2, 3].copy()
        self._lateral = np.zeros(2)  # the sideways give, around the search offset
        self._offset = np.zeros(2)  # the search's current offset
        self._bias = np.asarray(bias_world_n, float).copy()
        self.status = InsertStatus.PRESSING
        self.reason = ""
        self.peak_force_n = 0.0
        self._force_n = 0.0
        self._t_pressed: float | None = None  # since when the seat force has held
        self._t_progress = now_s  # when the part last went deeper
        self._best_above_m = np.inf
        self._blocked_above_m = np.inf
        self._waypoints: list[FloatArray] = []
        self._peck = "lift"  # the search's step: lift clear, move to the next offset, press
        self._z_clear_m = np.inf
        axis_x = T_world_release[:2, 0] / max(float(np.linalg.norm(T_world_release[:2, 0])), 1e-9)
        self._along, self._across = axis_x, np.array([-axis_x[1], axis_x[0]])

    @property
    def finished(self) -> bool:
        return self.status in (InsertStatus.SEATED, InsertStatus.BLOCKED)

    def force_world_n(self, wrench_tcp: FloatArray, T_world_tcp: FloatArray) -> FloatArray:
        """What the world pushes on the load now (N, world frame), the tare removed."""
        return -(external_force_world(wrench_tcp, T_world_tcp) - self._bias)

    def step(self, wrench_tcp: FloatArray, T_world_tcp: FloatArray, now_s: float, dt_s: float) -> FloatArray:
        """The next commanded TCP pose from the measured TCP pose and the wrist's raw reading."""
        c = self.config
        f = self.force_world_n(wrench_tcp, T_world_tcp)
        f_axial = float(f[2])
        self._force_n = float(np.linalg.norm(f))
        self.peak_force_n = max(self.peak_force_n, self._force_n)
        above = float(T_world_tcp[2, 3]) - self.z_seat_m
        if self.status is InsertStatus.UNLOADING:
            if f_axial < c.unload_force_n:
                self.status = InsertStatus.SEATED
            self._T[2, 3] += c.insert_speed_m_s * dt_s
            return self._T.copy()
        if self.status is InsertStatus.SEARCHING:
            self._search(f_axial, above, now_s, dt_s)
            if self.status is not InsertStatus.PRESSING:
                self._T[:2, 3] = self._xy_home + self._offset + self._lateral
                return self._T.copy()
        self._axial(f_axial, dt_s)
        if f_axial > c.contact_force_n:
            give = self._lateral + c.lateral_admittance_m_per_n_s * f[:2] * dt_s
            norm = float(np.linalg.norm(give))
            self._lateral = give if norm <= c.max_lateral_m else give * (c.max_lateral_m / norm)
        if above < self._best_above_m - 3e-4:
            self._best_above_m, self._t_progress = above, now_s
        self._t_pressed = (self._t_pressed or now_s) if f_axial >= c.seat_force_n else None
        pressed = self._t_pressed is not None and now_s - self._t_pressed >= c.seat_hold_s
        still = now_s - self._t_progress >= c.seat_hold_s  # pressed and no longer going deeper
        if pressed and still and above <= c.seat_window_m:
            self._seat(f"seated {1000 * above:+.1f} mm from the planned seat at {f_axial:.1f} N")
        elif above <= -c.overtravel_m + 5e-4:
            self._seat(f"no seat felt down to {1000 * c.overtravel_m:.0f} mm below the planned one")
        elif pressed and now_s - self._t_progress >= c.stall_s:
            self._start_search(above, now_s, float(T_world_tcp[2, 3]))
        self._T[:2, 3] = self._xy_home + self._offset + self._lateral
        return self._T.copy()

    def _axial(self, f_axial: float, dt_s: float) -> None:
        c = self.config
        if f_axial > c.force_limit_n or self._force_n > c.force_limit_n:  # too hard, whichever way: back up
            v = 3.0 * c.insert_speed_m_s
        else:  # down at full speed when free, still at the push force, back up above it
            v = float(np.clip(c.insert_speed_m_s * (f_axial / c.push_force_n - 1.0), -c.insert_speed_m_s, 0.03))
        self._T[2, 3] = max(self._T[2, 3] + v * dt_s, self.z_seat_m - c.overtravel_m)

    def _seat(self, reason: str) -> None:
        self.status, self.reason = InsertStatus.UNLOADING, reason

    def _start_search(self, above: float, now_s: float, z_tcp_m: float) -> None:
        c = self.config
        self.status, self._blocked_above_m = InsertStatus.SEARCHING, above
        self._waypoints = [d * self._along for d in c.search_along_m] + [d * self._across for d in c.search_across_m]
        self._waypoints.append(np.zeros(2))  # and back to the plan, to press once more before judging
        self._lateral = np.zeros(2)  # the pattern is about the planned pose
        self._z_clear_m = z_tcp_m + c.search_lift_m
        self._peck, self._t_pressed = "lift", None

    def _search(self, f_axial: float, above: float, now_s: float, dt_s: float) -> None:
        """Peck through the pattern: lift clear, move to the next offset, press again and see."""
        c = self.config
        if above < self._blocked_above_m - c.progress_m:  # it dropped in: press on from here
            self.status, self._t_progress = InsertStatus.PRESSING, now_s
            return
        if self._peck == "lift":
            self._T[2, 3] += 2.0 * c.insert_speed_m_s * dt_s
            if self._T[2, 3] >= self._z_clear_m and f_axial < c.contact_force_n:
                self._peck = "move"
        elif self._peck == "move":
            to_go = self._waypoints[0] - self._offset
            dist, step = float(np.linalg.norm(to_go)), c.search_speed_m_s * dt_s
            self._offset = self._offset + to_go * min(1.0, step / max(dist, 1e-12))
            if dist <= step:
                self._waypoints.pop(0)
                self._peck, self._t_pressed = "press", None
        else:
            self._axial(f_axial, dt_s)
            self._t_pressed = (self._t_pressed or now_s) if f_axial >= c.seat_force_n else None
            if self._t_pressed is None or now_s - self._t_pressed < c.seat_hold_s:
                return
            if self._waypoints:  # pressed here without dropping in: the next offset
                self._peck = "lift"
            elif above <= c.seat_accept_m:  # back at the plan, and no offset went deeper: this is the seat
                self._seat(f"seated {1000 * above:+.1f} mm from the planned seat (the search found no deeper spot)")
            else:
                self.status = InsertStatus.BLOCKED
                self.reason = (
                    f"insertion blocked {1000 * above:.1f} mm above the planned seat after the search "
                    f"(peak {self.peak_force_n:.1f} N)"
                )
