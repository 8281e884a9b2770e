"""The paper's Tables I–III from the stored episodes, as Markdown and CSV in the paper's layout.

Entries are successes/trials (``11/15``); *Mean* rows are the category's (or setting's) pooled success
rate in percent; the best entry of each row is bold in Markdown. Table III is the mean adaptation latency
under a single change (every adaptation of every stored single-change episode, pooled), with the median,
p95 and the number of adaptations beside it. Cells with no stored episode read ``—``.
"""

from __future__ import annotations

import csv
import io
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
    out: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        if r.setting == setting:
            out[r.method] += r.adaptation_latency_s
    return {m: np.asarray(v, float) for m, v in out.items()}


def _fmt_s(x: float) -> str:
    return f"{x * 1e3:.1f} ms" if x < 1.0 else f"{x:.3f} s"


def table_iii(rows: Sequence[EpisodeRow]) -> Table:
    lat = latencies(rows)
    header = ["Method", *(LABEL[m].replace(" (Ours)", "") for m in LATENCY_METHODS)]
    stats: list[list[str]] = [["Latency (mean)"], ["median"], ["p95"], ["adaptations"]]
    for m in LATENCY_METHODS:
        v = lat.get(m, np.zeros(0))
        if len(v):
            stats[0].append(_fmt_s(float(v.mean())))
            stats[1].append(_fmt_s(float(np.median(v))))
            stats[2].append(_fmt_s(float(np.percentile(v, 95))))
        else:
            stats[0] += ["—"]
            stats[1] += ["—"]
            stats[2] += ["—"]
        stats[3].append(str(len(v)))
    means = [float(lat[m].mean()) if len(lat.get(m, ())) else np.inf for m in LATENCY_METHODS]
    best = {1 + int(np.argmin(means))} if np.isfinite(min(means)) else set()
    return Table(
        "Table III — adaptation latency under a single change (this machine; CLEA: the declared model latency)",
        header,
        stats,
        [best, set(), set(), set()],
        left_columns=1,
    )
