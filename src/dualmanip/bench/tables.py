"""The paper's Tables I–III from the stored episodes, as Markdown and CSV in the paper's layout.

Entries are successes/trials (``11/15``); *Mean* rows are the category's (or setting's) pooled success
rate in percent, with its 95 % Wilson score interval in the row below; the best entry of each row is bold
in Markdown. Table III is the adaptation latency under a single change as the paper defines it (the mean
over independent updates: in each single-change episode, the first adaptation made on a frame taken after
the change began), and below it the in-loop distribution of every adaptation of those episodes (median,
p95, count) and the share of camera frames the tracking worker skipped because it was still busy. Cells
with no stored episode read ``—``.
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dualmanip.bench.grid import DYNAMIC_METHODS, DYNAMIC_SETTINGS, STATIC_METHODS
from dualmanip.bench.store import EpisodeRow

LABEL = {
    "rekep": "ReKep",
    "omnimanip": "OmniManip",
    "clea": "CLEA",
    "clea-qwen": "CLEA (Qwen)",
    "open-loop": "Open-loop",
    "dualmanip": "DualManip (Ours)",
}
TASK_LABEL = {
    "snake-placement": "Snake Placement",
    "toy-positioning": "Toy Positioning",
    "block-placement": "Block Placement",
    "ram-insertion": "RAM Insertion",
    "gpu-insertion": "GPU Insertion",
    "fan-placement": "Fan Placement",
}


@dataclass(frozen=True)
class Table:
    title: str
    header: list[str]
    rows: list[list[str]]
    bold: list[set[int]]  # per row, the columns to embolden in Markdown
    left_columns: int = 2  # label columns (left-aligned); the rest are centred

    def markdown(self) -> str:
        def cell(i: int, j: int, v: str) -> str:
            return f"**{v}**" if j in self.bold[i] else v

        lines = [f"**{self.title}**", "", "| " + " | ".join(self.header) + " |"]
        lines.append("|" + "|".join(":--" if j < self.left_columns else ":-:" for j in range(len(self.header))) + "|")
        lines += ["| " + " | ".join(cell(i, j, v) for j, v in enumerate(r)) + " |" for i, r in enumerate(self.rows)]
        return "\n".join(lines) + "\n"

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(self.header)
        w.writerows(self.rows)
        return buf.getvalue()


def _counts(rows: Sequence[EpisodeRow]) -> dict[tuple[str, str, str], tuple[int, int]]:
    c: dict[tuple[str, str, str], list[int]] = defaultdict(lambda: [0, 0])
    for r in rows:
        k = c[(r.task, r.setting, r.method)]
        k[0] += int(r.success)
        k[1] += 1
    return {k: (v[0], v[1]) for k, v in c.items()}


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (default 95 %); (0, 1) with no trials."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z / (1 + z * z / trials) * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends, not rounded inside
    hi = 1.0 if successes == trials else min(1.0, centre + half)
    return lo, hi


def _interval_text(successes: int, trials: int) -> str:
    if trials <= 0:
        return "—"
    lo, hi = wilson_interval(successes, trials)
    return f"[{100 * lo:.0f}, {100 * hi:.0f}]"


def _success_block(
    counts: dict[tuple[str, str, str], tuple[int, int]],
    group: str,
    tasks: Sequence[str],
    setting: str,
    methods: Sequence[str],
) -> tuple[list[list[str]], list[set[int]]]:
    rows, bold = [], []
    totals = {m: [0, 0] for m in methods}
    for i, t in enumerate(tasks):
        vals = []
        for m in methods:
            k, n = counts.get((t, setting, m), (0, 0))
            totals[m][0] += k
            totals[m][1] += n
            vals.append((k, n))
        rates = [k / n if n else -1.0 for k, n in vals]
        best = max(rates)
        rows.append([group if i == 0 else "", TASK_LABEL.get(t, t)] + [f"{k}/{n}" if n else "—" for k, n in vals])
        bold.append({2 + j for j, r in enumerate(rates) if r == best and r > 0})
    rates = [k / n if n else -1.0 for k, n in totals.values()]
    best = max(rates)
    rows.append(["", "*Mean*"] + [f"{100 * r:.1f}%" if r >= 0 else "—" for r in rates])
    bold.append({2 + j for j, r in enumerate(rates) if r == best and r > 0})
    rows.append(["", "*95 % CI*"] + [_interval_text(k, n) for k, n in totals.values()])
    bold.append(set())
    return rows, bold


def table_i(rows: Sequence[EpisodeRow], categories: dict[str, list[str]]) -> Table:
    counts = _counts(rows)
    out, bold = [], []
    for cat, label in (("general", "General"), ("assembly", "Assembly")):
        r, b = _success_block(counts, label, categories.get(cat, []), "static", STATIC_METHODS)
        out += r
        bold += b
    header = ["Category", "Task", *(LABEL[m] for m in STATIC_METHODS)]
    return Table("Table I — static setting (successes/trials; Mean: success rate)", header, out, bold)


def table_ii(rows: Sequence[EpisodeRow], general_tasks: Sequence[str]) -> Table:
    counts = _counts(rows)
    out, bold = [], []
    for s in DYNAMIC_SETTINGS:
        r, b = _success_block(counts, s.capitalize(), general_tasks, s, DYNAMIC_METHODS)
        out += r
        bold += b
    header = ["Setting", "Task", *(LABEL[m] for m in DYNAMIC_METHODS)]
    return Table("Table II — dynamic settings (successes/trials; Mean: success rate)", header, out, bold)


LATENCY_METHODS = ("rekep", "omnimanip", "clea", "clea-qwen", "dualmanip")


def latencies(rows: Sequence[EpisodeRow], setting: str = "single-change") -> dict[str, np.ndarray]:
    """Every adaptation latency (s) of every episode of ``setting``, pooled per method."""
    out: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        if r.setting == setting:
            out[r.method] += r.adaptation_latency_s
    return {m: np.asarray(v, float) for m, v in out.items()}


def first_after_change(row: EpisodeRow) -> float | None:
    """The latency (s) of the episode's first adaptation on a frame taken once the change had begun: one
    independent update per episode, the paper's Table III measure. None without a change or such an update."""
    start = row.timeline.get("change_started_s")
    if start is None:
        return None
    for a in row.adaptations:
        frame_s, latency_s = a.get("frame_s"), a.get("latency_s")
        if isinstance(frame_s, int | float) and isinstance(latency_s, int | float) and frame_s >= start - 1e-9:
            return float(latency_s)
    return None


def skipped_frames(row: EpisodeRow) -> tuple[int, int]:
    """(frames skipped, frames taken): the camera frames that arrived while one of the worker's jobs ran
    (after its start, before its result) and that no later job took, and the frames the jobs took."""
    taken = {round(float(t), 6) for a in row.adaptations if isinstance(t := a.get("frame_s"), int | float)}
    env = row.config.get("env")
    rates = env.get("rates") if isinstance(env, dict) else None
    hz = float(rates.get("camera_hz", 10.0)) if isinstance(rates, dict) else 10.0
    skipped: set[float] = set()
    for a in row.adaptations:
        start, ready = a.get("start_s"), a.get("ready_s")
        if not (isinstance(start, int | float) and isinstance(ready, int | float)):
            continue
        first, last = math.floor(start * hz + 1e-6) + 1, math.ceil(ready * hz - 1e-6) - 1
        skipped |= {t for k in range(first, last + 1) if (t := round(k / hz, 6)) not in taken}
    return len(skipped), len(taken)


def format_latency(x: float) -> str:
    """Seconds as ``12.3 ms`` below a second, else ``6.376 s``."""
    return f"{x * 1e3:.1f} ms" if x < 1.0 else f"{x:.3f} s"


def table_iii(rows: Sequence[EpisodeRow]) -> Table:
    single = [r for r in rows if r.setting == "single-change"]
    lat = latencies(single)
    header = ["Method", *(LABEL[m].replace(" (Ours)", "") for m in LATENCY_METHODS)]
    stats: list[list[str]] = [
        ["Latency (mean of first updates after the change)"],
        ["updates (episodes)"],
        ["in loop: median"],
        ["in loop: p95"],
        ["in loop: adaptations"],
        ["frames skipped, worker busy"],
    ]
    means = []
    for m in LATENCY_METHODS:
        mine = [r for r in single if r.method == m]
        firsts = [x for x in (first_after_change(r) for r in mine) if x is not None]
        means.append(float(np.mean(firsts)) if firsts else np.inf)
        stats[0].append(format_latency(means[-1]) if firsts else "—")
        stats[1].append(str(len(firsts)))
        v = lat.get(m, np.zeros(0))
        stats[2].append(format_latency(float(np.median(v))) if len(v) else "—")
        stats[3].append(format_latency(float(np.percentile(v, 95))) if len(v) else "—")
        stats[4].append(str(len(v)))
        skipped = [skipped_frames(r) for r in mine]
        n_skip, n_taken = sum(s for s, _ in skipped), sum(t for _, t in skipped)
        stats[5].append(f"{100 * n_skip / (n_skip + n_taken):.0f}%" if n_skip + n_taken else "—")
    best = {1 + int(np.argmin(means))} if np.isfinite(min(means)) else set()
    return Table(
        "Table III — adaptation latency under a single change (this machine; CLEA: the declared model latency)",
        header,
        stats,
        [best, *(set() for _ in stats[1:])],
        left_columns=1,
    )
