"""The interface every manipulation method implements (DualManip and each baseline).

A method lives inside the episode loop (:mod:`dualmanip.runtime.episode`): it is reset with the
instruction and the first observation, sees every control tick's observation (new camera frames arrive at
the camera rate; compare ``frame.time_s``), and returns the next robot command. What it may use is in
:class:`MethodContext` — the robot's own kinematics, the shared segmenter (the oracle in simulation, the
same for every method), the scene catalogue (names a planner grounds against) and the latency policy. It
never receives simulator state.

Latency in the loop: a method charges its computation to the clock through ``ctx.charge(...)`` /
:class:`~dualmanip.runtime.clock.LatencyScheduler`; a result computed from a frame at time ``t`` may be
acted on only at ``t + latency_s``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from dualmanip.backends import Backends
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.latency import MODEL_CALL, LatencyMode, LatencyModel, LatencyProfile
from dualmanip.runtime.timeline import Timeline
from dualmanip.scene import Catalogue
from dualmanip.types import Observation


@dataclass(frozen=True)
class LatencyPolicy:
    """How computation is charged to simulated time. Model calls: a declared figure per call kind (the
    paper's measurements by default) or the measured wall-clock time of a real endpoint
    (``vlm_call_s=None``). Local computation: ``mode`` (see :mod:`dualmanip.runtime.latency`) —
    ``measured`` wall time, or ``modelled`` from a latency profile (``profile_path``; None: the shipped
    profile of the 2-core reference CPU)."""

    vlm_call_s: float | None = 6.376  # GPT-5.6 call, the paper's Table III
    local_vlm_call_s: float = 4.329  # Qwen3.5-2B local
    mode: LatencyMode = "measured"
    profile_path: str | None = None

    @property
    def model(self) -> LatencyModel:
        """The :class:`~dualmanip.runtime.latency.LatencyModel` that charges local work (profile loaded once)."""
        return _latency_model(self.mode, self.profile_path)

    def describe(self) -> dict[str, object]:
        """What a stored row records about how its latency was charged."""
        return {"vlm_call_s": self.vlm_call_s, "local_vlm_call_s": self.local_vlm_call_s, **self.model.describe()}


@functools.lru_cache(maxsize=8)
def _latency_model(mode: LatencyMode, profile_path: str | None) -> LatencyModel:
    profile = LatencyProfile.load(Path(profile_path)) if profile_path and mode == "modelled" else None
    return LatencyModel(mode, profile)


@dataclass
class MethodContext:
    kinematics: ArmKinematics
    segmenter: Any  # dualmanip.semantic.segmentation.Segmenter (the shared one)
    catalogue: Catalogue
    instruction: str
    rates: Rates
    latency: LatencyPolicy = field(default_factory=LatencyPolicy)
    seed: int = 0
    timeline: Timeline = field(default_factory=Timeline)  # the loop marks its milestones here
    backends: Backends = field(default_factory=Backends)  # the planner and grasp detector every method uses

    @property
    def segmentation_kind(self) -> str:
        """The work kind of a segmentation: a real model's call (measured) or the oracle's (modelled)."""
        return "segmentation" if self.backends.segmenter == "oracle" else f"{MODEL_CALL}segmentation"


@dataclass
class MethodStats:
    """What a method reports at the end of an episode (for `dualmanip run` and the benchmark)."""

    geometric_updates: int = 0
    replans: int = 0
    adaptation_latency_s: list[float] = field(default_factory=list)
    rejected_grasps: int = 0
    notes: list[str] = field(default_factory=list)
    # initial-grasp candidates the feasibility check refused, by the first check that refused each
    grasp_refusals: dict[str, int] = field(default_factory=dict)


class Method(Protocol):
    name: str

    def reset(self, ctx: MethodContext, obs: Observation) -> None: ...

    def step(self, obs: Observation) -> RobotCommand | None:
        """One control tick: the next command (None = hold still)."""
        ...

    @property
    def done(self) -> bool:
        """The method considers the task finished (or given up: see ``failure_reason``)."""
        ...

    @property
    def failure_reason(self) -> str: ...

    @property
    def stats(self) -> MethodStats: ...
