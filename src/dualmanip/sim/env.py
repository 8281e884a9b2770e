"""A Gymnasium-style episode: ``reset(seed)`` → observation, ``step(command)`` → observation, … .

Observations hold what a real robot has: the latest frame of each camera (rendered at the camera rate,
with seeded stereo depth noise by default) and proprioception. Simulator truth — the layout, object
poses, the perturbation — stays inside; the referee (:meth:`TaskEnv.success`) and the oracle read it
through :meth:`TaskEnv.task_state`, methods never do.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from dualmanip.cell import CAMERAS
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.mjcf import FINGER_PAD_GEOMS
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.timeline import Timeline
from dualmanip.sim.cameras import CameraRig
from dualmanip.sim.depth_noise import StereoDepthNoise
from dualmanip.sim.gl import configure_gl
from dualmanip.sim.perturbation import PerturbationPlan, Perturber
from dualmanip.sim.robot_io import SimRobotIO
from dualmanip.sim.simulation import Simulation
from dualmanip.sim.tasks.base import Layout, Setting, SuccessResult, Task, TaskState
from dualmanip.sim.tasks.common import LayoutError
from dualmanip.sim.tasks.registry import check_setting, get_task
from dualmanip.sim.world import WorldSpec
from dualmanip.types import CameraFrame, FloatArray, Observation

LAYOUT_ATTEMPTS = 8  # layouts drawn per seed until the setting's change is valid in one


@dataclass(frozen=True)
class EnvConfig:
    rates: Rates = field(default_factory=lambda: Rates(camera_hz=10.0))
    camera_width_px: int = 320
    camera_height_px: int = 240
    cameras: tuple[str, ...] = CAMERAS
    render: bool = True
    depth_noise: bool = True
    shadows: bool = False  # shadows double the RGB cost on software GL and no method needs them
    max_episode_s: float | None = None  # None: the task's own limit
    # The gripper's fingers move as one, as the 2F-140's linkage makes them (robot.mjcf.robot_equality_xml);
    # False: two independent finger servos, the cell of revisions before the coupling (grid of 277c009).
    coupled_fingers: bool = WorldSpec.coupled_fingers


def _seed_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """Independent generators for the layout, the perturbation and the sensor noise."""
    return tuple(np.random.default_rng([seed, k]) for k in range(3))  # type: ignore[return-value]


class TaskEnv:
    def __init__(self, task: Task | str, setting: str = "static", config: EnvConfig = EnvConfig()) -> None:
        self.task = get_task(task) if isinstance(task, str) else task
        self.setting: Setting = check_setting(setting)
        self.config = config
        self.sim: Simulation | None = None
        self.rig: CameraRig | None = None
        self.layout: Layout | None = None
        self.frames: dict[str, CameraFrame] = {}
        self._tick = 0
        # Draw each frame's passes only when something reads them (sim.deferred): exact, and for the loop's
        # own thread only, so for sequenced (modelled-latency) episodes.
        self.defer_frames = False
        if config.render:
            configure_gl()

    # -- episode ---------------------------------------------------------------------------------------
    def reset(self, seed: int) -> tuple[Observation, dict[str, Any]]:
        rng_layout, rng_perturb, self._rng_noise = _seed_streams(seed)
        self.seed = seed
        self.layout, self.plan = self._layout_and_change(rng_layout, rng_perturb, seed)
        self.close_renderer()
        self.sim = Simulation(
            self.task.scene(self.layout),
            world=WorldSpec(coupled_fingers=self.config.coupled_fingers),
            rates=self.config.rates,
            model_name=self.task.name,
        )
        for joint, q in self.task.initial_joint_qpos(self.layout).items():
            adr = self.sim.model.jnt_qposadr[self.sim.id("joint", joint)]
            self.sim.data.qpos[adr : adr + len(q)] = q
        mujoco.mj_forward(self.sim.model, self.sim.data)
        self.io = SimRobotIO(self.sim)
        self._state = TaskState(self.sim.model, self.sim.data)
        self._active = self.task.catalogue().get(self.task.active_object)
        self.perturber = Perturber(self.sim.model, self.sim.data, self.plan, trigger_body=self._active.root_body)
        pads = self.sim.model.geom_bodyid[[self.sim.id("geom", g) for g in FINGER_PAD_GEOMS]]
        self._pad_bodies = np.unique(pads)  # body ids as arrays, once: the grasp check runs every step
        self._active_bodies = np.unique([self._state.body_id(b) for b in self._active.bodies])
        self._noise = StereoDepthNoise() if self.config.depth_noise else None
        self.frames = {}
        self._tick = 0
        self.timeline: Timeline | None = None
        self.scoring: dict[str, float] = {}
        self._planned_centre: FloatArray | None = None
        self._settle()
        if self.config.render:
            self.rig = CameraRig(
                self.sim.model,
                width_px=self.config.camera_width_px,
                height_px=self.config.camera_height_px,
                cameras=self.config.cameras,
                shadows=self.config.shadows,
            )
            self._render()
        return self.observation(), {"seed": seed, "task": self.task.name, "setting": self.setting}

    def _layout_and_change(
        self, rng_layout: np.random.Generator, rng_perturb: np.random.Generator, seed: int
    ) -> tuple[Layout, PerturbationPlan]:
        """The seed's layout and scene change; a layout that leaves the setting no valid change is drawn
        again (from the same streams, so every other seed's episode is unchanged)."""
        for attempt in range(LAYOUT_ATTEMPTS):
            layout = self.task.sample_layout(rng_layout, seed)
            try:
                return layout, self.task.perturbation(self.setting, rng_perturb, layout)
            except LayoutError:
                if attempt == LAYOUT_ATTEMPTS - 1:
                    raise
        raise AssertionError("unreachable")

    def _settle(self) -> None:
        """Let objects come to rest on the table before the episode clock starts (robot held at home)."""
        assert self.sim is not None
        hold = self.io.hold()
        for _ in range(int(0.5 / self.sim.rates.control_dt_s)):
            self.io.apply(hold)
            self.sim.step_control()
        self.sim.data.time = 0.0
        self.io.last_command = None

    def attach(self, timeline: Timeline) -> None:
        """Follow an episode's timeline (a single change waits for the first approved grasp) and mark the
        world's milestones on it: the change's start and end, and when both pads first touch the object."""
        self.timeline = timeline

        def heard(name: str, time_s: float, pose: FloatArray | None) -> None:
            if name in ("released", "insertion_blocked") and pose is not None:
                if not self.scoring:  # the first placement's errors: where it let go, or was stopped
                    self._score_release(pose)
                return
            self.perturber.on_milestone(name, time_s, pose, self.io.proprio().T_world_tcp[:3, 3])

        timeline.subscribe(heard)

    # -- scoring (privileged: for the report only) -------------------------------------------------------
    def _object_centre(self) -> FloatArray:
        """The active object's true centre of mass (world, m)."""
        assert self.sim is not None
        return np.array(self.sim.data.subtree_com[self._state.body_id(self._active.root_body)], float)

    def _score_release(self, plan: FloatArray) -> None:
        """At the first release: the method's in-hand estimate and release plan against the truth. The
        method's object frame is the one it fitted to the observed points; its origin stands for the
        object's centre, compared with the true centre of mass (so a view-biased centre counts as error)."""
        T_tcp_plan, T_obj_plan = plan[0], plan[1]
        T_tcp_now = self.io.proprio().T_world_tcp
        predicted = (T_tcp_now @ np.linalg.inv(T_tcp_plan) @ T_obj_plan)[:3, 3]  # the estimate, at the real TCP
        centre = self._object_centre()
        self.scoring = {
            "in_hand_error_mm": round(1e3 * float(np.linalg.norm(predicted - centre)), 2),
            "release_error_mm": round(1e3 * float(np.linalg.norm(T_obj_plan[:3, 3] - centre)), 2),
            "arm_error_mm": round(1e3 * float(np.linalg.norm(T_tcp_now[:3, 3] - T_tcp_plan[:3, 3])), 2),
        }
        self._planned_centre = T_obj_plan[:3, 3].copy()

    def score(self) -> dict[str, float]:
        """What was measured against the simulator's truth for the report: the first release's in-hand,
        release and arm errors (mm), and how far across (x, y) from the planned centre the object came to
        rest (mm; it may fall further down on purpose)."""
        out = dict(self.scoring)
        if self._planned_centre is not None:
            off = self._object_centre()[:2] - self._planned_centre[:2]
            out["rest_offset_xy_mm"] = round(1e3 * float(np.linalg.norm(off)), 2)
        return out

    def step(self, command: RobotCommand | None = None) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        assert self.sim is not None, "call reset() first"
        self.io.apply(command if command is not None else self.io.hold())
        grasped = self.object_grasped()
        self.perturber.update(self.sim.time_s, self.io.proprio().T_world_tcp[:3, 3], grasped)
        if self.timeline is not None:
            now = self.sim.time_s
            if grasped:
                self.timeline.mark("grasped", now)
            if self.perturber.started_at_s is not None:
                self.timeline.mark("change_started", self.perturber.started_at_s)
            if self.perturber.ended_at_s is not None:
                self.timeline.mark("change_ended", self.perturber.ended_at_s)
        self.sim.step_control()
        self._tick += 1
        period = max(1, round(self.config.rates.control_hz / self.config.rates.camera_hz))
        if self.config.render and self._tick % period == 0:
            self._render()
        limit = self.config.max_episode_s or self.task.max_episode_s
        truncated = self.sim.time_s >= limit
        return self.observation(), 0.0, False, truncated, {"perturbation_events": list(self.perturber.events)}

    def _render(self) -> None:
        assert self.rig is not None and self.sim is not None
        data, now = self.sim.data, self.sim.time_s
        if self.defer_frames:
            state = copy.copy(data)  # one copy serves every camera of this instant
            for name in self.config.cameras:
                self.frames[name] = self.rig.capture(state, name, time_s=now, noise=self._noise, rng=self._rng_noise)
            return
        for name in self.config.cameras:
            self.frames[name] = self.rig.render(data, name, time_s=now, noise=self._noise, rng=self._rng_noise)

    def observation(self) -> Observation:
        assert self.sim is not None
        return Observation(time_s=self.sim.time_s, frames=dict(self.frames), proprio=self.io.proprio())

    # -- referee (privileged) ---------------------------------------------------------------------------
    def task_state(self) -> TaskState:
        """Simulator truth for the referee and the oracle. Never pass this to a method."""
        return self._state

    def object_grasped(self) -> bool:
        """Both pads touch the active object (referee's view; the robot's own detector is proprio-only)."""
        assert self.sim is not None
        d = self.sim.data
        if d.ncon == 0:
            return False
        bodies = self.sim.model.geom_bodyid[d.contact.geom[: d.ncon]]  # (ncon, 2), one array read per step
        on_pad, on_active = np.isin(bodies, self._pad_bodies), np.isin(bodies, self._active_bodies)
        touching = np.concatenate(
            [bodies[on_pad[:, 0] & on_active[:, 1], 0], bodies[on_pad[:, 1] & on_active[:, 0], 1]]
        )
        return len(np.unique(touching)) == 2

    def success(self) -> SuccessResult:
        return self.task.check_success(self._state)

    def close_renderer(self) -> None:
        if self.rig is not None:
            self.rig.close()
            self.rig = None

    def close(self) -> None:
        self.close_renderer()

    def __enter__(self) -> TaskEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["EnvConfig", "RobotCommand", "TaskEnv"]
