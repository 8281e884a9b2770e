"""The paper's own figures (Tables I–III), and this store's cells set beside them.

Each of the paper's entries is successes of 15 real-robot trials. A cell here *agrees* when the paper's
success rate lies inside this run's 95 % Wilson interval for the cell; otherwise this run is *higher* or
*lower*. The paper's trials are few too, so "lower" says the two differ beyond this run's sampling
error, not that either is wrong; the failure classes beside each cell say what went wrong here.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

from dualmanip.bench.failures import row_class
from dualmanip.bench.grid import tasks_by_category
from dualmanip.bench.store import EpisodeRow
from dualmanip.bench.tables import LABEL, TASK_LABEL, first_after_change, format_latency, wilson_interval

PAPER_TRIALS = 15
_METHODS_I = ("rekep", "omnimanip", "clea", "dualmanip")
_METHODS_II = ("rekep", "omnimanip", "clea", "open-loop", "dualmanip")
_TABLE_I = {  # the paper's Table I: static, successes of 15
    "snake-placement": (8, 12, 11, 12),
    "toy-positioning": (10, 11, 12, 12),
    "block-placement": (9, 12, 11, 11),
    "ram-insertion": (1, 0, 0, 4),
    "gpu-insertion": (4, 6, 5, 7),
    "fan-placement": (9, 12, 11, 12),
}
_TABLE_II = {  # the paper's Table II: successes of 15
    "single-change": {
        "snake-placement": (5, 2, 9, 0, 10),
        "toy-positioning": (7, 1, 10, 0, 9),
        "block-placement": (7, 9, 10, 0, 10),
    },
    "continuous": {
        "snake-placement": (3, 1, 0, 0, 8),
        "toy-positioning": (4, 0, 0, 0, 7),
        "block-placement": (6, 7, 0, 0, 9),
    },
}
#: The paper's Table III: mean adaptation latency (s) under a single change, over 20 updates.
PAPER_LATENCY_S = {"rekep": 0.0772, "omnimanip": 0.2313, "clea": 6.376, "clea-qwen": 4.329, "dualmanip": 0.1387}


def paper_successes() -> dict[tuple[str, str, str], int]:
    """(task, setting, method) -> the paper's successes of :data:`PAPER_TRIALS`."""
    out = {(t, "static", m): k for t, ks in _TABLE_I.items() for m, k in zip(_METHODS_I, ks, strict=True)}
    for setting, tasks in _TABLE_II.items():
        out |= {(t, setting, m): k for t, ks in tasks.items() for m, k in zip(_METHODS_II, ks, strict=True)}
    return out


def verdict(successes: int, trials: int, paper_rate: float) -> str:
    """``agrees`` when ``paper_rate`` lies in the 95 % Wilson interval of ``successes``/``trials``."""
    lo, hi = wilson_interval(successes, trials)
    return "agrees" if lo <= paper_rate <= hi else ("higher here" if paper_rate < lo else "lower here")


def comparison_table(rows: Sequence[EpisodeRow]) -> str:
    """Markdown: every cell of the paper's Tables I–II beside this store's, with the verdict and this
    store's failure classes; then each setting's mean; then Table III's latency beside the paper's."""
    cells: dict[tuple[str, str, str], list[EpisodeRow]] = {}
    for r in rows:
        cells.setdefault((r.task, r.setting, r.method), []).append(r)
    lines = [
        "| setting | task | method | here | 95 % interval | paper | verdict | failures here |",
        "|:--|:--|:--|:-:|:-:|:-:|:--|:--|",
    ]
    pooled: dict[tuple[str, str], list[int]] = {}
    assembly = set(tasks_by_category().get("assembly", []))
    for (task, setting, method), k_paper in paper_successes().items():
        rs = cells.get((task, setting, method), [])
        if not rs:
            continue
        k, n = sum(r.success for r in rs), len(rs)
        lo, hi = wilson_interval(k, n)
        classes = Counter(row_class(r) for r in rs if not r.success)
        why = ", ".join(f"{c} {m}" for c, m in classes.most_common())
        cat = "assembly" if task in assembly else "general"
        acc = pooled.setdefault((f"{setting}, {cat}" if setting == "static" else setting, method), [0, 0, 0, 0])
        acc[0], acc[1], acc[2], acc[3] = acc[0] + k, acc[1] + n, acc[2] + k_paper, acc[3] + PAPER_TRIALS
        lines.append(
            f"| {setting} | {TASK_LABEL.get(task, task)} | {LABEL.get(method, method)} | {k}/{n} | "
            f"[{100 * lo:.0f}, {100 * hi:.0f}] % | {k_paper}/{PAPER_TRIALS} | "
            f"{verdict(k, n, k_paper / PAPER_TRIALS)} | {why} |"
        )
    lines += ["", "| setting | method | here | 95 % interval | paper | verdict |", "|:--|:--|:-:|:-:|:-:|:--|"]
    for (group, method), (k, n, kp, np_) in pooled.items():
        lo, hi = wilson_interval(k, n)
        lines.append(
            f"| {group} | {LABEL.get(method, method)} | {100 * k / n:.1f} % | [{100 * lo:.0f}, {100 * hi:.0f}] % "
            f"| {100 * kp / np_:.1f} % | {verdict(k, n, kp / np_)} |"
        )
    lines += ["", "| method | Table III here (mean of first updates) | updates | paper |", "|:--|:-:|:-:|:-:|"]
    for method, paper_s in PAPER_LATENCY_S.items():
        firsts = [
            x
            for r in rows
            if r.method == method and r.setting == "single-change"
            if (x := first_after_change(r)) is not None
        ]
        here = format_latency(sum(firsts) / len(firsts)) if firsts else "—"
        lines.append(f"| {LABEL.get(method, method)} | {here} | {len(firsts)} | {format_latency(paper_s)} |")
    return "\n".join(lines) + "\n"


__all__ = ["PAPER_LATENCY_S", "PAPER_TRIALS", "comparison_table", "paper_successes", "verdict"]
