"""Adaptation latency of every method side by side, in one run (``dualmanip latency --methods …``).

Each method runs the same episode (same task, setting and seed: the same scene and the same change), one
after another in this process, and the first ``updates`` adaptations it makes are kept (the paper averages
20). For the geometric methods (DualManip, ReKep, OmniManip) an adaptation's latency is the measured wall
time of one update (segmented cloud → reconstructed grasp); for CLEA it is the model calls' charged
latency (verification + re-plan, the declared figure), since its embedded stand-in for the model takes
milliseconds. Ratios are to DualManip's mean. Measured in one process, one after another, so the
machine's load is the same for all of them as far as that can be arranged.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dualmanip.bench.grid import EpisodeSpec
from dualmanip.errors import ConfigError

SIDE_BY_SIDE = ("dualmanip", "rekep", "omnimanip", "clea", "clea-qwen")
DECLARED = {"clea", "clea-qwen"}


def side_by_side(
    methods: tuple[str, ...] = SIDE_BY_SIDE,
    task: str = "block-placement",
    setting: str = "single-change",
    seed: int = 0,
    updates: int = 20,
    on_method: Callable[[str], object] | None = None,
) -> dict[str, object]:
    from dualmanip.bench.executor import run_spec

    if not methods:
        raise ConfigError("no methods to time")
    out: dict[str, dict[str, object]] = {}
    for m in methods:
        if on_method is not None:
            on_method(m)
        row = run_spec(EpisodeSpec(task, setting, m, seed))
        if row.crashed:
            raise ConfigError(f"{m}'s episode crashed: {row.reason}")
        v = np.asarray(row.adaptation_latency_s[:updates], float) * 1e3
        out[m] = {
            "adaptations": len(v),
            "mean_ms": round(float(v.mean()), 2) if len(v) else None,
            "median_ms": round(float(np.median(v)), 2) if len(v) else None,
            "p95_ms": round(float(np.percentile(v, 95)), 2) if len(v) else None,
            "kind": "declared model latency" if m in DECLARED else "measured wall time",
            "episode": "success" if row.success else f"failure: {row.reason}",
        }
    ref = out.get("dualmanip", {}).get("mean_ms")
    for d in out.values():
        d["ratio_to_dualmanip"] = round(d["mean_ms"] / ref, 2) if ref and d["mean_ms"] is not None else None  # type: ignore[operator]
    return {"task": task, "setting": setting, "seed": seed, "updates": updates, "methods": out}


def render(report: dict[str, object]) -> str:
    lines = [
        f"adaptation latency, {report['task']} / {report['setting']} / seed {report['seed']}, "
        f"first {report['updates']} adaptations per method",
        f"{'method':<11} {'n':>3} {'mean':>10} {'median':>10} {'p95':>10} {'× DualManip':>12}  kind",
    ]
    for m, d in report["methods"].items():  # type: ignore[attr-defined]

        def f(x: object) -> str:
            return "—" if x is None else f"{x:.1f} ms"

        r = d["ratio_to_dualmanip"]
        lines.append(
            f"{m:<11} {d['adaptations']:>3} {f(d['mean_ms']):>10} {f(d['median_ms']):>10} {f(d['p95_ms']):>10} "
            f"{'—' if r is None else f'{r:.2f}':>12}  {d['kind']}"
        )
    return "\n".join(lines)
