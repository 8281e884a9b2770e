"""What an episode runs on: a :class:`Cell` — a robot, its cameras, a clock and what the task names.

The episode runner (:func:`~dualmanip.runtime.episode.run_episode`) and every method see the world only
through these interfaces, so the same code runs on the simulator
(:class:`~dualmanip.sim.cell.SimCell`), on a real robot (:class:`RealCell` over a :class:`~dualmanip.robot.io.Robot`
and :class:`Camera`\\ s) and on a recorded bag (``dualmanip replay``):

* :class:`Camera` — timestamped RGB-D frames with their intrinsics and ``T_world_cam``;
* :class:`~dualmanip.robot.io.Robot` — proprioception in, joint and gripper commands out;
* a segmenter (:class:`~dualmanip.semantic.segmentation.Segmenter`), a planner
  (:class:`~dualmanip.semantic.planner.Planner`) and a grasp detector
  (:class:`~dualmanip.interaction.grasp_sampler.GraspSampler`), each chosen by name
  (:class:`~dualmanip.backends.Backends`): the embedded defaults or the real models.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from typing import Protocol

import numpy as np

from dualmanip.errors import InvalidInputError, WorkspaceError
from dualmanip.robot.io import Robot, RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.timeline import Timeline
from dualmanip.scene import Catalogue
from dualmanip.semantic.segmentation import Segmenter
from dualmanip.types import CameraFrame, FloatArray, Observation


class Camera(Protocol):
    """One RGB-D camera of the cell, by name (``wrist``, ``fixed``)."""

    name: str

    def frame(self) -> CameraFrame | None:
        """The newest frame (its ``time_s`` on the cell's clock), or None when none has arrived yet."""
        ...


class Verdict(Protocol):
    @property
    def success(self) -> bool: ...

    @property
    def reason(self) -> str: ...


class Cell(Protocol):
    """An episode's world, as a method sees it, and the clock that runs it."""

    @property
    def name(self) -> str:
        """The task's (or the cell's) name."""
        ...

    @property
    def setting(self) -> str: ...

    @property
    def instruction(self) -> str: ...

    @property
    def catalogue(self) -> Catalogue: ...

    @property
    def rates(self) -> Rates: ...

    @property
    def segmenter(self) -> Segmenter:
        """The shared one: every method sees the same masks."""
        ...

    def reset(self, seed: int) -> Observation:
        """Start an episode; the first observation."""
        ...

    def step(self, command: RobotCommand | None) -> tuple[Observation, bool]:
        """One control period with ``command`` (None: hold); the next observation and whether time is up."""
        ...

    def hold(self) -> RobotCommand: ...

    def attach(self, timeline: Timeline) -> None:
        """Follow the episode's milestones (a simulated change waits for the first approved grasp)."""
        ...

    def verdict(self) -> Verdict:
        """Whether the task succeeded, and why (the simulator's referee; a real cell's operator)."""
        ...

    def events(self) -> list[str]:
        """What happened to the scene, for the record (the simulator's changes; nothing on a real cell)."""
        ...

    def scoring(self) -> dict[str, float]:
        """What was measured against the world's truth for the report (the simulator's placement errors;
        nothing on a real cell). Never shown to a method."""
        ...

    def close(self) -> None: ...


class _Unjudged:
    success = False
    reason = "not judged: a real cell has no referee; check the scene"


class RealCell:
    """A :class:`Cell` over a real robot and cameras, paced by the wall clock at the control rate; its time
    (the episode's limit, :meth:`watch`'s duration) is the robot's clock, its proprioception's ``time_s``.

    Nothing here knows the hardware: the user's :class:`~dualmanip.robot.io.Robot` and :class:`Camera`
    implementations do (``docs/real-robot.md``). Every command has passed the method's feasibility check
    and the gate before it reaches :meth:`step`; the robot backend validates it once more.
    """

    setting = "real"

    def __init__(
        self,
        robot: Robot,
        cameras: Sequence[Camera],
        *,
        name: str,
        instruction: str,
        catalogue: Catalogue,
        segmenter: Segmenter,
        rates: Rates = Rates(camera_hz=10.0),
        max_episode_s: float = 60.0,
        sleep: bool = True,
        workspace_m: tuple[FloatArray, FloatArray] | None = None,
    ) -> None:
        if not cameras:
            raise InvalidInputError("a cell needs at least one camera")
        self.robot, self.cameras = robot, list(cameras)
        self.workspace_m = workspace_m
        self._kinematics: ArmKinematics | None = None
        self.name, self.instruction, self.catalogue, self.segmenter = name, instruction, catalogue, segmenter
        self.rates, self.max_episode_s, self.sleep = rates, max_episode_s, sleep
        self._t0 = 0.0

    def observe(self) -> Observation:
        """The cameras' newest frames and the robot's measured state, now."""
        frames = {c.name: f for c in self.cameras if (f := c.frame()) is not None}
        proprio = self.robot.proprio()
        return Observation(time_s=proprio.time_s, frames=frames, proprio=proprio)

    def reset(self, seed: int) -> Observation:
        obs = self.observe()
        self._t0 = obs.time_s
        return obs

    def watch(self, duration_s: float) -> Iterator[Observation]:
        """Observations at the camera rate for ``duration_s`` of the robot's clock, commanding nothing (a
        dry run: ``dualmanip live`` without ``--execute``)."""
        first = self.observe()
        yield first
        while True:
            if self.sleep:
                time.sleep(1.0 / self.rates.camera_hz)
            obs = self.observe()
            if obs.time_s - first.time_s >= duration_s:
                return
            yield obs

    def step(self, command: RobotCommand | None) -> tuple[Observation, bool]:
        t_next = time.monotonic() + self.rates.control_dt_s
        if command is not None:
            self._check_workspace(command)
        self.robot.apply(command if command is not None else self.robot.hold())
        if self.sleep:
            time.sleep(max(0.0, t_next - time.monotonic()))
        obs = self.observe()
        return obs, obs.time_s - self._t0 >= self.max_episode_s

    def _check_workspace(self, command: RobotCommand) -> None:
        """The last guard before the robot: a joint target whose TCP leaves the calibrated workspace is not
        sent; the arm is told to hold and the episode ends with a WorkspaceError."""
        if self.workspace_m is None:
            return
        if self._kinematics is None:
            self._kinematics = ArmKinematics.for_robot()
        p = self._kinematics.fk(command.q_target_rad)[:3, 3]
        lo, hi = self.workspace_m
        if np.all(p >= lo) and np.all(p <= hi):
            return
        self.robot.apply(self.robot.hold())
        raise WorkspaceError(
            f"refused a command: its TCP target {np.round(p, 3).tolist()} m is outside the calibrated workspace "
            f"{np.round(lo, 3).tolist()} – {np.round(hi, 3).tolist()} m; the arm holds"
        )

    def hold(self) -> RobotCommand:
        return self.robot.hold()

    def attach(self, timeline: Timeline) -> None:
        pass  # nothing in a real cell waits for the method's milestones

    def verdict(self) -> Verdict:
        return _Unjudged()

    def events(self) -> list[str]:
        return []

    def scoring(self) -> dict[str, float]:
        return {}

    def close(self) -> None:
        pass
