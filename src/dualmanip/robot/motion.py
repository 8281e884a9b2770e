"""Joint-space motion under the iiwa's velocity limits, and Cartesian servoing toward a moving target.

* :class:`JointTrajectory` — a synchronised minimum-jerk move from ``q_start`` to ``q_goal`` whose duration
  is set so that no joint's peak speed exceeds its limit (min-jerk peaks at 1.875x the mean speed).
* :class:`CartesianServo` — each control tick, one damped-least-squares step toward the latest target,
  with the TCP's linear/angular speed and every joint's speed capped. Because it re-reads the target every
  tick, a target that moves while the arm moves is followed smoothly: this is how adapted grasps reach the
  robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.types import FloatArray

_MIN_JERK_PEAK = 1.875


@dataclass(frozen=True)
class JointTrajectory:
    q_start_rad: FloatArray
    q_goal_rad: FloatArray
    duration_s: float

    @classmethod
    def plan(
        cls, q_start: FloatArray, q_goal: FloatArray, dq_limit_rad_s: FloatArray, *, speed_scale: float = 0.5
    ) -> JointTrajectory:
        """Shortest min-jerk move whose peak joint speeds stay within ``speed_scale`` x the limits."""
        if not 0 < speed_scale <= 1.0:
            raise ValueError("speed_scale must be in (0, 1]")
        dq = np.abs(np.asarray(q_goal, float) - np.asarray(q_start, float))
        duration = float(np.max(_MIN_JERK_PEAK * dq / (np.asarray(dq_limit_rad_s) * speed_scale)))
        return cls(np.asarray(q_start, float).copy(), np.asarray(q_goal, float).copy(), max(duration, 1e-3))

    def at(self, t_s: float) -> FloatArray:
        """Joint target at ``t_s`` seconds after the start (clamped to the ends)."""
        s = float(np.clip(t_s / self.duration_s, 0.0, 1.0))
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5
        return self.q_start_rad + blend * (self.q_goal_rad - self.q_start_rad)

    def velocity_at(self, t_s: float) -> FloatArray:
        s = float(np.clip(t_s / self.duration_s, 0.0, 1.0))
        dblend = (30 * s**2 - 60 * s**3 + 30 * s**4) / self.duration_s
        return dblend * (self.q_goal_rad - self.q_start_rad)


@dataclass(frozen=True)
class ServoLimits:
    max_linear_speed_m_s: float = 0.35
    max_angular_speed_rad_s: float = 1.2
    joint_speed_scale: float = 0.8  # fraction of the iiwa's joint speed limits


class CartesianServo:
    """Stateless-per-tick servo: ``step(q, T_target, dt)`` returns the next joint target."""

    def __init__(self, kinematics: ArmKinematics, limits: ServoLimits = ServoLimits()) -> None:
        self.kin = kinematics
        self.limits = limits

    def step(self, q_rad: FloatArray, T_world_tcp_target: FloatArray, dt_s: float) -> tuple[FloatArray, float, float]:
        """Next joint target and the remaining (position m, rotation rad) error before the step."""
        lim = self.limits
        T_now = self.kin.fk(q_rad)
        err = self.kin.pose_error(q_rad, T_world_tcp_target)
        pos_err, rot_err = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        # Intermediate target no further than one tick's worth of TCP motion.
        frac = min(
            1.0,
            lim.max_linear_speed_m_s * dt_s / max(pos_err, 1e-12),
            lim.max_angular_speed_rad_s * dt_s / max(rot_err, 1e-12),
        )
        T_step = _interpolate(T_now, T_world_tcp_target, frac)
        q_next, _ = self.kin.dls_step(q_rad, T_step, max_step_rad=np.inf)
        dq = q_next - q_rad
        dq_max = self.kin.dq_limit * lim.joint_speed_scale * dt_s
        scale = float(np.max(np.abs(dq) / dq_max))
        if scale > 1.0:
            dq /= scale
        return np.clip(q_rad + dq, self.kin.q_lower, self.kin.q_upper), pos_err, rot_err


def _interpolate(T_a: FloatArray, T_b: FloatArray, frac: float) -> FloatArray:
    from scipy.spatial.transform import Rotation, Slerp

    if frac >= 1.0:
        return T_b
    out = np.eye(4)
    out[:3, 3] = T_a[:3, 3] + frac * (T_b[:3, 3] - T_a[:3, 3])
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T_a[:3, :3], T_b[:3, :3]])))
    out[:3, :3] = slerp([frac]).as_matrix()[0]
    return out
