"""Backing off before a re-plan: open the gripper, rise, and return to the ready posture.

Shared by DualManip and the baselines. The first plan was made from the ready posture, where both cameras
see the object; near the object the wrist camera is inside its minimum range and the arm hides the object
from the fixed camera, so a re-plan looks at the scene from there again.
"""

from __future__ import annotations

from collections.abc import Generator

from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.types import FloatArray, Observation

OPEN_M = 0.14  # gripper command while backing off: fully open


def back_off_steps(
    obs: Observation, q_cmd: FloatArray | None, kin: ArmKinematics, *, rise_m: float, dt_s: float
) -> Generator[RobotCommand | None, Observation, Observation]:
    """Straight up by ``rise_m`` (at most to 0.45 m) from ``q_cmd`` (None: the measured joints), never
    dragging the open fingers across the object, then home; returns the first observation from there."""
    from dualmanip.robot.motion import CartesianServo, JointTrajectory

    assert obs.proprio is not None
    q = (q_cmd if q_cmd is not None else obs.proprio.q_rad).copy()
    T = kin.fk(q)
    T[2, 3] = min(T[2, 3] + rise_m, 0.45)
    servo = CartesianServo(kin)
    t_end = obs.time_s + 2.0
    while obs.time_s < t_end:
        q, pe, _ = servo.step(q, T, dt_s)
        obs = yield RobotCommand(q.copy(), OPEN_M)
        if pe < 0.01:
            break
    traj = JointTrajectory.plan(q, kin.q_rest, kin.dq_limit, speed_scale=0.6)
    t0 = obs.time_s
    while obs.time_s - t0 < traj.duration_s + 0.3:  # then home, and a fresh frame from there
        obs = yield RobotCommand(traj.at(obs.time_s - t0), OPEN_M)
    return obs
