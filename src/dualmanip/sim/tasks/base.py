"""What a task is: its scene, catalogue, randomisation, perturbations, success check and oracle hints.

A task file defines one :class:`Task` subclass and registers it (see :mod:`.registry`). Its docstring
states *Task description / Randomisations / Success conditions* (ManiSkill style).

Privilege boundary: everything here may read simulator truth (poses, contacts) — it is the world, the
oracle and the referee. Methods never receive a :class:`TaskState`; they get camera frames, masks from the
shared segmenter, proprioception and the instruction.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import mujoco
import numpy as np

from dualmanip.errors import UnknownNameError
from dualmanip.geometry import make_T
from dualmanip.scene import Catalogue
from dualmanip.sim.tasks.common import LayoutError
from dualmanip.sim.world import SceneExtras
from dualmanip.types import FloatArray

if TYPE_CHECKING:
    from dualmanip.sim.perturbation import PerturbationPlan

Setting = Literal["static", "single-change", "continuous"]
SETTINGS: tuple[Setting, ...] = ("static", "single-change", "continuous")
Category = Literal["general", "assembly"]


@dataclass(frozen=True)
class Layout:
    """One seed's randomised scene: world poses of objects and any task parameters."""

    seed: int
    poses: dict[str, FloatArray]  # body name → T_world_body at reset
    params: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SuccessResult:
    """The referee's verdict; ``failure``: its class (one of :data:`VERDICT_FAILURES`), "" on success."""

    success: bool
    reason: str
    failure: str = ""


# What a failed verdict can say, task by task alike (``bench --report-only --failures`` counts them).
VERDICT_FAILURES = (
    "placement off",
    "on the rim",
    "seated short",
    "across the slot",
    "tilted",
    "not released",
    "still moving",
)


class TaskState:
    """Read-only simulator truth handed to success checks, perturbations and the oracle."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model, self.data = model, data

    def body_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise UnknownNameError("body", name, [])
        return i

    def T_world(self, body: str) -> FloatArray:
        i = self.body_id(body)
        return make_T(self.data.xmat[i].reshape(3, 3).copy(), self.data.xpos[i].copy())

    def pos(self, body: str) -> FloatArray:
        return self.data.xpos[self.body_id(body)].copy()

    def speed(self, body: str) -> float:
        """Linear speed (m/s) of a body's frame origin."""
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, self.body_id(body), vel, 0)
        return float(np.linalg.norm(vel[3:]))

    def in_contact(self, bodies_a: tuple[str, ...], bodies_b: tuple[str, ...]) -> bool:
        ida = {self.body_id(b) for b in bodies_a}
        idb = {self.body_id(b) for b in bodies_b}
        gb = self.model.geom_bodyid
        for c in self.data.contact[: self.data.ncon]:
            b1, b2 = gb[c.geom1], gb[c.geom2]
            if (b1 in ida and b2 in idb) or (b2 in ida and b1 in idb):
                return True
        return False


@dataclass(frozen=True)
class GraspHint:
    """Oracle-only: where to grasp the active object, in its root body's frame (TCP pose)."""

    body: str
    T_body_grasp: FloatArray


class Task(abc.ABC):
    """One manipulation task. Subclasses set the class attributes and implement the methods."""

    name: str
    instruction: str
    category: Category
    active_object: str  # catalogue name of the object the robot moves
    max_episode_s: float = 45.0

    @abc.abstractmethod
    def catalogue(self) -> Catalogue: ...

    @abc.abstractmethod
    def sample_layout(self, rng: np.random.Generator, seed: int) -> Layout:
        """A valid random layout (re-sample internally until valid; raise if impossible)."""

    @abc.abstractmethod
    def scene(self, layout: Layout) -> SceneExtras:
        """MJCF fragments for this layout (objects, fixtures, the hidden perturber)."""

    @abc.abstractmethod
    def check_success(self, state: TaskState) -> SuccessResult: ...

    @abc.abstractmethod
    def oracle_grasp(self, state: TaskState) -> FloatArray:
        """Privileged: a good ``T_world_tcp`` grasp of the active object now."""

    @abc.abstractmethod
    def oracle_place(self, state: TaskState, T_world_tcp: FloatArray, T_tcp_object: FloatArray) -> FloatArray:
        """Privileged: the ``T_world_tcp`` at which to release, given the TCP now and the object in hand."""

    def initial_joint_qpos(self, layout: Layout) -> dict[str, FloatArray]:
        """Joint name → qpos to start this layout from instead of the compiled rest pose (e.g. a curved
        chain: its rest shape stays the straight template). Default: none."""
        return {}

    def perturbation_body(self) -> str:
        """The body the hidden perturber grabs (default: the active object's root)."""
        return self.catalogue().get(self.active_object).root_body

    def perturbation(self, setting: Setting, rng: np.random.Generator, layout: Layout) -> PerturbationPlan:
        """This seed's scene change (default: drag/turn the perturbation body, keeping it valid)."""
        from dualmanip.sim.perturbation import PerturbationPlan

        start = layout.poses[self.perturbation_body()][:3, 3]
        for _ in range(100):
            plan = PerturbationPlan.sample(setting, self.perturbation_body(), rng)
            if self.perturbation_valid(layout, start + np.array([*plan.displacement_m, 0.0])):
                return plan
        raise LayoutError(f"{self.name}: no valid perturbation for seed {layout.seed}")

    def perturbation_valid(self, layout: Layout, new_pos_world_m: FloatArray) -> bool:
        """Whether a single change may move the object to ``new_pos_world_m`` (override per task)."""
        return True
