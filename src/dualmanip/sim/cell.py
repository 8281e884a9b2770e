"""The simulator as a :class:`~dualmanip.runtime.cell.Cell`: a task world, its oracle segmenter and its referee."""

from __future__ import annotations

import dataclasses
import weakref

import numpy as np
from numpy.typing import NDArray

from dualmanip.backends import Backends
from dualmanip.robot.io import RobotCommand
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.timeline import Timeline
from dualmanip.scene import Catalogue
from dualmanip.semantic.segmentation import Segmenter
from dualmanip.sim.deferred import carries_ids, without_segmentation
from dualmanip.sim.env import TaskEnv
from dualmanip.sim.oracle_segmenter import OracleSegmenter
from dualmanip.sim.tasks.base import SuccessResult
from dualmanip.types import CameraFrame, Observation


class SimCell:
    """``SimCell(env)``: the episode runner's view of a :class:`~dualmanip.sim.env.TaskEnv`.

    The frames it hands on carry no geom ids, as a real camera's do not; the simulator's id image of each
    stays with the cell, for the oracle segmenter alone, as long as anyone holds the frame (a method that
    segments its plan's first frame seconds later still can).
    """

    def __init__(self, env: TaskEnv, *, backends: Backends = Backends(), defer_frames: bool = False) -> None:
        """``defer_frames``: draw a frame's images only when read (exact; the loop's thread only, so for
        sequenced episodes: :mod:`dualmanip.sim.deferred`)."""
        self.env, self.backends = env, backends
        env.defer_frames = defer_frames
        # (camera, time) of a handed-on frame -> the simulator's own frame (its id image), while the frame lives
        self._ids: dict[tuple[str, float], CameraFrame] = {}
        self._last: dict[str, CameraFrame] = {}  # per camera: the last frame handed on
        self.name, self.setting = env.task.name, env.setting
        self.instruction = env.task.instruction
        self.catalogue: Catalogue = env.task.catalogue()
        self.rates: Rates = env.config.rates
        self.segmenter: Segmenter  # the oracle over this episode's simulator, or SAM 3 (set by reset)

    def reset(self, seed: int) -> Observation:
        obs, _ = self.env.reset(seed)
        assert self.env.sim is not None
        self._ids.clear()
        self._last.clear()
        self.segmenter = OracleSegmenter(self.env.sim.model, self.env.sim.data, self.catalogue, id_image=self._id_image)
        return self._strip(obs)

    def step(self, command: RobotCommand | None) -> tuple[Observation, bool]:
        obs, _, _, truncated, _ = self.env.step(command)
        return self._strip(obs), truncated

    def _strip(self, obs: Observation) -> Observation:
        frames = {}
        for name, f in obs.frames.items():
            if not carries_ids(f):
                frames[name] = f
                continue
            last = self._last.get(name)
            if last is None or last.time_s != f.time_s:
                last = without_segmentation(f)
                key = (name, f.time_s)
                self._ids[key] = f  # its id image is drawn (if deferred) only when the segmenter asks
                weakref.finalize(last, self._ids.pop, key, None)  # forgotten with the frame
                self._last[name] = last
            frames[name] = last
        return dataclasses.replace(obs, frames=frames)

    def _id_image(self, frame: CameraFrame) -> NDArray[np.int32] | None:
        own = self._ids.get((frame.camera, frame.time_s))
        return None if own is None else own.segmentation

    def hold(self) -> RobotCommand:
        return self.env.io.hold()

    def attach(self, timeline: Timeline) -> None:
        self.env.attach(timeline)

    def verdict(self) -> SuccessResult:
        return self.env.success()

    def scoring(self) -> dict[str, float]:
        return self.env.score()

    def events(self) -> list[str]:
        return [f"{t:.2f}s {e}" for t, e in self.env.perturber.events]

    @property
    def time_s(self) -> float:
        return self.env.sim.time_s if self.env.sim is not None else 0.0

    def close(self) -> None:
        self.env.close()
