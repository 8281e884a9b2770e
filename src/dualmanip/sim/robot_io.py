"""The simulator's robot backend: :class:`~dualmanip.robot.io.Robot` over MuJoCo's ``MjData``."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dualmanip.errors import InvalidInputError, require_finite
from dualmanip.geometry import make_T
from dualmanip.robot import mjcf as robot_mjcf
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.pick import PickPhase, PickPrimitive
from dualmanip.robot.spec import ROBOTIQ_2F140
from dualmanip.sim.simulation import Simulation
from dualmanip.types import FloatArray, Proprioception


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
        sensors = [sim.id("sensor", n) for n in robot_mjcf.FT_SENSORS]
        self.ft_adr = np.concatenate([m.sensor_adr[i] + np.arange(3) for i in sensors])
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
            wrench_tcp=d.sensordata[self.ft_adr].copy(),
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


def run_pick(
    io: SimRobotIO,
    primitive: PickPrimitive,
    T_world_grasp: FloatArray,
    *,
    max_time_s: float = 20.0,
    on_tick: Callable[[float], None] | None = None,
) -> PickPhase:
    """Drive a pick to completion in simulation (blocking; for tests, the oracle and `doctor`)."""
    sim = io.sim
    dt = sim.rates.control_dt_s
    primitive.reset(T_world_grasp, io.proprio())
    t_end = sim.time_s + max_time_s
    while not primitive.finished and sim.time_s < t_end:
        io.apply(primitive.step(io.proprio(), io.finger_speed_m_s(), dt))
        sim.step_control()
        if on_tick is not None:
            on_tick(sim.time_s)
    if not primitive.finished:
        primitive._enter(PickPhase.FAILED, sim.time_s, f"pick did not finish in {max_time_s:.0f} s")
    return primitive.phase
