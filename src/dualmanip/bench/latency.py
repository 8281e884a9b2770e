"""Adaptation latency of every method side by side, in one run (``dualmanip latency --methods …``), and
the latency profile that ``--latency modelled`` charges (``--save-profile FILE``).

Each method runs the same episodes (same tasks, setting and seeds: the same scenes and the same changes),
one after another in this process, and its first ``updates`` adaptations per episode are kept (the paper
averages 20). An adaptation's latency is measured at the boundary every method shares: from the frame's
arrival to the proposed grasp, segmentation and cloud fusion included (the worker's wait for a frame, if
any, too). For CLEA it is the model calls' charged latency (verification + re-plan, the declared figure),
since its embedded stand-in for the model takes milliseconds. Ratios are to DualManip's mean. Measured in
one process, one after another, so the machine's load is the same for all of them as far as that can be
arranged.

Every piece of work the episodes did (:func:`~dualmanip.runtime.latency.collect_work`) is kept too: its
median wall time per object and kind is the latency profile.
"""

from __future__ import annotations

import platform
from collections import defaultdict
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from dualmanip.bench.grid import EpisodeSpec
from dualmanip.errors import ConfigError
from dualmanip.runtime.latency import LatencyProfile, WorkItem, collect_work
from dualmanip.runtime.method import LatencyPolicy

if TYPE_CHECKING:
    from dualmanip.config import RunConfig

SIDE_BY_SIDE = ("dualmanip", "rekep", "omnimanip", "clea", "clea-qwen")
PROFILE_METHODS = ("dualmanip", "rekep", "omnimanip", "clea", "open-loop")  # clea-qwen does clea's work
DECLARED = {"clea", "clea-qwen"}


def machine() -> str:
    """A one-line description of this machine (for the profile's header)."""
    import os

    return f"{platform.machine()} {os.cpu_count()} cores, {platform.system()} {platform.release()}"


def side_by_side(
    methods: Sequence[str] = SIDE_BY_SIDE,
    tasks: Sequence[str] = ("block-placement",),
    setting: str | None = "single-change",
    seeds: Sequence[int] = (0,),
    updates: int = 20,
    *,
    latency: LatencyPolicy = LatencyPolicy(),
    config: RunConfig | None = None,
    on_episode: Callable[[str, str, int], object] | None = None,
) -> tuple[dict[str, object], list[WorkItem]]:
    """The side-by-side report and every piece of work done. ``setting`` None: each task's grid settings
    (single-change and continuous for the general tasks, static for the assembly ones)."""
    from dualmanip.bench.executor import run_spec
    from dualmanip.bench.grid import tasks_by_category

    if not methods or not tasks or not seeds:
        raise ConfigError("no methods, tasks or seeds to time")
    general = set(tasks_by_category()["general"])
    out: dict[str, dict[str, object]] = {}
    work: list[WorkItem] = []
    for m in methods:
        lat: list[float] = []
        outcomes = []
        for task in tasks:
            settings = [setting] if setting else (["single-change", "continuous"] if task in general else ["static"])
            for sett in settings:
                for seed in seeds:
                    if on_episode is not None:
                        on_episode(m, f"{task} {sett}", seed)
                    with collect_work() as items:
                        row = run_spec(EpisodeSpec(task, sett, m, seed, latency=latency, config=config))
                    if row.crashed:
                        raise ConfigError(f"{m}'s episode ({task}, {sett}, seed {seed}) crashed: {row.reason}")
                    work += items
                    lat += row.adaptation_latency_s[:updates]
                    outcomes.append("success" if row.success else f"failure: {row.reason}")
        v = np.asarray(lat, float) * 1e3
        out[m] = {
            "adaptations": len(v),
            "mean_ms": round(float(v.mean()), 2) if len(v) else None,
            "median_ms": round(float(np.median(v)), 2) if len(v) else None,
            "p95_ms": round(float(np.percentile(v, 95)), 2) if len(v) else None,
            "kind": "declared model latency" if m in DECLARED else f"{latency.mode} computation",
            "episodes": outcomes,
        }
    ref = out.get("dualmanip", {}).get("mean_ms")
    for d in out.values():
        d["ratio_to_dualmanip"] = round(d["mean_ms"] / ref, 2) if ref and d["mean_ms"] is not None else None  # type: ignore[operator]
    report = {
        "tasks": list(tasks),
        "setting": setting or "grid",
        "seeds": list(seeds),
        "updates": updates,
        "latency": latency.describe(),
        "methods": out,
        "work_ms": work_summary(work),
    }
    return report, work


def work_summary(items: Sequence[WorkItem]) -> dict[str, dict[str, float]]:
    """Per kind (pooled over objects): count, median and p95 wall time in ms."""
    groups: dict[str, list[float]] = defaultdict(list)
    for i in items:
        groups[i.kind].append(i.wall_s * 1e3)
    return {
        k: {"n": len(v), "median_ms": round(float(np.median(v)), 3), "p95_ms": round(float(np.percentile(v, 95)), 3)}
        for k, v in sorted(groups.items())
    }


def profile_from(items: Sequence[WorkItem], revision: str) -> LatencyProfile:
    if not items:
        raise ConfigError("no work was recorded: nothing to build a latency profile from")
    return LatencyProfile.from_items(items, machine=machine(), revision=revision)


def render(report: dict[str, object]) -> str:
    lines = [
        f"adaptation latency, {', '.join(report['tasks'])} / {report['setting']} / seeds {report['seeds']}, "  # type: ignore[arg-type]
        f"first {report['updates']} adaptations per episode, frame arrival → proposed grasp",
        f"{'method':<11} {'n':>4} {'mean':>10} {'median':>10} {'p95':>10} {'× DualManip':>12}  kind",
    ]

    def f(x: object) -> str:
        return "—" if x is None else f"{x:.1f} ms"

    for m, d in report["methods"].items():  # type: ignore[attr-defined]
        r = d["ratio_to_dualmanip"]
        lines.append(
            f"{m:<11} {d['adaptations']:>4} {f(d['mean_ms']):>10} {f(d['median_ms']):>10} {f(d['p95_ms']):>10} "
            f"{'—' if r is None else f'{r:.2f}':>12}  {d['kind']}"
        )
    lines.append("work per kind (wall time): n, median, p95")
    for k, d in report["work_ms"].items():  # type: ignore[attr-defined]
        lines.append(f"  {k:<24} {d['n']:>6} {d['median_ms']:>9.2f} ms {d['p95_ms']:>9.2f} ms")
    return "\n".join(lines)
