"""One episode: a cell (the simulator, a real robot, a bag), a method, and the cell's verdict.

This is the function the CLI (`dualmanip run`), the demo and the benchmark call. The method gets the
observation every control tick and returns commands; every command goes through the robot backend's
validation; after the method finishes (or the episode's time runs out) the scene settles and the cell
judges the outcome (the simulator's success check).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from dualmanip.backends import Backends
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.runtime.cell import Cell
from dualmanip.runtime.failures import classify
from dualmanip.runtime.method import LatencyPolicy, Method, MethodContext
from dualmanip.runtime.timeline import Timeline

if TYPE_CHECKING:
    from dualmanip.sim.env import TaskEnv


@dataclass(frozen=True)
class EpisodeResult:
    task: str
    setting: str
    method: str
    seed: int
    success: bool
    reason: str
    method_status: str
    sim_time_s: float
    wall_time_s: float
    geometric_updates: int
    replans: int
    rejected_grasps: int
    adaptation_latency_median_ms: float | None
    adaptation_latency_p95_ms: float | None
    perturbation_events: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    adaptation_latency_s: list[float] = field(default_factory=list)  # every adaptation, seconds
    # every job of the method's tracking worker (and CLEA's re-plan cycles): AdaptationRecord.to_dict()
    adaptations: list[dict[str, object]] = field(default_factory=list)
    latency: dict[str, object] = field(default_factory=dict)  # how computation was charged (LatencyPolicy)
    timeline: dict[str, float | None] = field(default_factory=dict)  # Timeline.to_dict(): the milestones
    scoring: dict[str, float] = field(default_factory=dict)  # Cell.scoring(): errors against truth (report only)
    failure: str = ""  # why it failed, in one class (runtime.failures.classify); "" on success
    grasp_refusals: dict[str, int] = field(default_factory=dict)  # MethodStats.grasp_refusals

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def run_episode(
    cell: Cell | TaskEnv,
    method: Method,
    seed: int,
    *,
    latency: LatencyPolicy = LatencyPolicy(),
    backends: Backends = Backends(),
    settle_s: float = 1.5,
    on_tick: Callable[[Cell, Method], None] | None = None,
) -> EpisodeResult:
    """One episode of ``method`` on ``cell`` (a :class:`~dualmanip.sim.env.TaskEnv` is wrapped in a
    :class:`~dualmanip.sim.cell.SimCell`). The method is reset with the first observation and stepped every
    control period until it is done or time is up; then the arm holds for ``settle_s`` and the cell judges.
    ``backends``: the planner and grasp detector the method uses (and, for a simulated cell built here,
    its segmenter)."""
    if not hasattr(cell, "verdict"):  # a TaskEnv: the simulator's cell
        from dualmanip.sim.cell import SimCell

        # Sequenced work runs in this thread, so a frame's images can wait until something reads them.
        deferred = latency.model.sequenced
        cell = cast(Cell, SimCell(cast("TaskEnv", cell), backends=backends, defer_frames=deferred))
    cell = cast(Cell, cell)
    wall0 = time.perf_counter()
    obs = cell.reset(seed)
    timeline = Timeline()
    cell.attach(timeline)
    ctx = MethodContext(
        kinematics=ArmKinematics.for_robot(),
        segmenter=cell.segmenter,
        catalogue=cell.catalogue,
        instruction=cell.instruction,
        rates=cell.rates,
        latency=latency,
        seed=seed,
        timeline=timeline,
        backends=backends,
    )
    method.reset(ctx, obs)
    truncated = False
    while not method.done and not truncated:
        obs, truncated = cell.step(method.step(obs))
        if on_tick is not None:
            on_tick(cell, method)
    hold = cell.hold()
    for _ in range(int(settle_s / cell.rates.control_dt_s)):
        obs, _ = cell.step(hold)
        if on_tick is not None:
            on_tick(cell, method)
    verdict = cell.verdict()
    st = method.stats
    lat = np.asarray(st.adaptation_latency_s) * 1e3
    status = method.failure_reason or ("finished" if method.done else "episode time limit")
    reason = (
        verdict.reason
        if verdict.success or not method.failure_reason
        else f"{verdict.reason} ({method.failure_reason})"
    )
    return EpisodeResult(
        task=cell.name,
        setting=cell.setting,
        method=method.name,
        seed=seed,
        success=verdict.success,
        reason=reason,
        method_status=status,
        sim_time_s=round(obs.time_s, 3),
        wall_time_s=round(time.perf_counter() - wall0, 3),
        geometric_updates=st.geometric_updates,
        replans=st.replans,
        rejected_grasps=st.rejected_grasps,
        adaptation_latency_median_ms=round(float(np.median(lat)), 2) if len(lat) else None,
        adaptation_latency_p95_ms=round(float(np.percentile(lat, 95)), 2) if len(lat) else None,
        perturbation_events=cell.events(),
        notes=list(st.notes),
        adaptation_latency_s=[round(float(x), 6) for x in st.adaptation_latency_s],
        adaptations=[a.to_dict() for a in getattr(method, "adaptations", [])],
        latency=latency.describe(),
        timeline=timeline.to_dict(),
        scoring=cell.scoring(),
        grasp_refusals=dict(st.grasp_refusals),
        failure=classify(verdict.success, status, getattr(verdict, "failure", ""), timeline.to_dict()),
    )
