"""The compliant insertion against placement by position alone, on the assembly tasks' own fixtures.

For each task, scene (seed) and release offset, the oracle picks the part (privileged: this checks the
shared place primitive, not a method) and places it at the oracle's release pose moved by the offset
(in the TCP's axes: x along the pinched edge, so along a slot; y across it; z deeper), once by position
alone and once with :mod:`~dualmanip.robot.compliance`; the task's success check judges each, in a fresh
scene. ``dualmanip insertion-check`` prints the table.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass

import numpy as np

from dualmanip.robot.compliance import ComplianceConfig
from dualmanip.robot.pick import PickPhase
from dualmanip.robot.place import PlaceConfig, PlacePhase, PlacePrimitive
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.oracle import oracle_pick, oracle_release
from dualmanip.types import FloatArray

# Offsets (mm: along, across, deeper): within the fixtures' lead-in, just past it, and the plan's depth off.
DEFAULT_OFFSETS_MM: tuple[tuple[float, float, float], ...] = (
    (0, 0, 0),
    (2, 0, 0),
    (3, 0, 0),
    (-3, 0, 0),
    (5, 0, 0),
    (0, 2.5, 0),
    (0, -3, 0),
    (0, 0, 4),
    (0, 0, -4),
)
SETTLE_S = 1.0


@dataclass(frozen=True)
class InsertionTrial:
    task: str
    seed: int
    offset_mm: tuple[float, float, float]
    mode: str  # "position" or "compliant"
    success: bool
    failure: str  # the verdict's class, or "place failed"
    reason: str
    insertion: str  # how the compliant insertion ended ("" by position)
    peak_force_n: float | None  # the largest external force the compliant phase read

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def offset_pose(T_world_tcp: FloatArray, offset_mm: tuple[float, float, float]) -> FloatArray:
    """``T_world_tcp`` moved by ``offset_mm`` in its own axes."""
    T = np.array(T_world_tcp, dtype=float)
    T[:3, 3] += T[:3, :3] @ (np.asarray(offset_mm, dtype=float) / 1000.0)
    return T


def run_trial(task: str, seed: int, offset_mm: tuple[float, float, float], compliant: bool) -> InsertionTrial:
    env = TaskEnv(task, "static", EnvConfig(render=False))
    try:
        env.reset(seed)
        assert env.sim is not None
        dt = env.sim.rates.control_dt_s

        def step(command: object, _phase: str) -> bool:
            return bool(env.step(command)[3])  # type: ignore[arg-type]

        mode = "compliant" if compliant else "position"
        pick, kin = oracle_pick(env, step)
        if pick.phase is not PickPhase.DONE:
            why = f"oracle pick failed: {pick.failure_reason}"
            return InsertionTrial(task, seed, offset_mm, mode, False, "no grasp", why, "", None)
        place = PlacePrimitive(kin, PlaceConfig(compliance=ComplianceConfig() if compliant else None))
        place.reset(offset_pose(oracle_release(env), offset_mm), env.io.proprio(), q_cmd=pick.q_cmd)
        truncated = False
        while not place.finished and not truncated:
            truncated = step(place.step(env.io.proprio(), dt), "place")
        hold = env.io.hold()
        for _ in range(int(SETTLE_S / dt)):
            step(hold, "settle")
        verdict = env.success()
        ins = place.insertion
        failure = verdict.failure or ("" if verdict.success else "other")
        if place.phase is not PlacePhase.DONE and not verdict.success:
            failure = "place failed"
        return InsertionTrial(
            task,
            seed,
            offset_mm,
            mode,
            verdict.success,
            failure,
            verdict.reason if place.phase is PlacePhase.DONE else f"{place.failure_reason}; {verdict.reason}",
            ins.reason if ins is not None else "",
            round(ins.peak_force_n, 1) if ins is not None else None,
        )
    finally:
        env.close()


def insertion_check(
    tasks: Iterable[str],
    seeds: Iterable[int],
    offsets_mm: Iterable[tuple[float, float, float]] = DEFAULT_OFFSETS_MM,
    *,
    on_trial: Callable[[InsertionTrial], None] | None = None,
) -> Iterator[InsertionTrial]:
    """Every (task, seed, offset), by position and compliantly, one after another."""
    from dualmanip.sim.tasks.registry import get_task

    tasks, seeds, offsets = list(tasks), list(seeds), list(offsets_mm)
    for t in tasks:
        get_task(t)  # an unknown name fails here, before any trial
    for t in tasks:
        for s in seeds:
            for off in offsets:
                for compliant in (False, True):
                    trial = run_trial(t, s, off, compliant)
                    if on_trial is not None:
                        on_trial(trial)
                    yield trial
