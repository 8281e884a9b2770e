"""A simulated episode recorded as a rosbag2 (``dualmanip record``): what a real cell's recorder would
write — colour, depth, camera info, joint states, tf — plus the oracle segmenter's masks of every object
and region on every frame (named as simulator truth; see :mod:`dualmanip.bag.recorded_masks`)."""

from __future__ import annotations

from pathlib import Path

from dualmanip.bag.recorded_masks import all_labels
from dualmanip.bag.writer import BagWriter
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.mjcf import ARM_JOINTS, FINGER_JOINTS
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.timeline import Timeline
from dualmanip.scene import Catalogue
from dualmanip.semantic.segmentation import Segmenter
from dualmanip.sim.calibration import sim_calibration
from dualmanip.sim.cell import SimCell
from dualmanip.sim.env import TaskEnv
from dualmanip.sim.tasks.base import SuccessResult
from dualmanip.types import Observation

CALIBRATION_NAME = "cell.yaml"


class RecordingCell:
    """A :class:`~dualmanip.sim.cell.SimCell` that writes what it shows to a bag at ``path`` (a new folder),
    the simulated cell's calibration file in it (``<path>/cell.yaml``)."""

    def __init__(self, cell: SimCell, path: Path) -> None:
        self.cell, self.path = cell, Path(path)
        self.writer: BagWriter | None = None
        self._last: dict[str, float] = {}
        self._labels = all_labels(cell.catalogue)
        self.calibration_path = self.path / CALIBRATION_NAME

    # the Cell protocol, delegated
    @property
    def name(self) -> str:
        return self.cell.name

    @property
    def setting(self) -> str:
        return self.cell.setting

    @property
    def instruction(self) -> str:
        return self.cell.instruction

    @property
    def catalogue(self) -> Catalogue:
        return self.cell.catalogue

    @property
    def rates(self) -> Rates:
        return self.cell.rates

    @property
    def segmenter(self) -> Segmenter:
        return self.cell.segmenter

    @property
    def env(self) -> TaskEnv:
        return self.cell.env

    def hold(self) -> RobotCommand:
        return self.cell.hold()

    def attach(self, timeline: Timeline) -> None:
        self.cell.attach(timeline)

    def verdict(self) -> SuccessResult:
        return self.cell.verdict()

    def scoring(self) -> dict[str, float]:
        return self.cell.scoring()

    def events(self) -> list[str]:
        return self.cell.events()

    def reset(self, seed: int) -> Observation:
        obs = self.cell.reset(seed)
        cal = sim_calibration(self.cell.env)
        self.writer = BagWriter(self.path, cal, joint_names=ARM_JOINTS + FINGER_JOINTS)
        cal.save(self.calibration_path)
        self.writer.episode(
            obs.time_s,
            {
                "task": self.cell.name,
                "setting": self.cell.setting,
                "seed": seed,
                "instruction": self.cell.instruction,
                "catalogue": self.cell.catalogue.to_dict(),
            },
        )
        self._last.clear()
        self._write(obs)
        return obs

    def step(self, command: RobotCommand | None) -> tuple[Observation, bool]:
        obs, done = self.cell.step(command)
        self._write(obs)
        return obs, done

    def _write(self, obs: Observation) -> None:
        assert self.writer is not None and obs.proprio is not None
        env = self.cell.env
        assert env.sim is not None
        fingers = env.sim.data.qpos[env.io.finger_q_adr]
        self.writer.joints(obs.proprio, (float(fingers[0]), float(fingers[1])))
        for name, f in obs.frames.items():
            if self._last.get(name) == f.time_s:
                continue
            self._last[name] = f.time_s
            self.writer.frame(f)
            seg = self.cell.segmenter
            self.writer.masks(name, f.time_s, {lab: seg.segment(f, lab).mask for lab in self._labels})

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        self.cell.close()
