"""Why an episode failed, in one class: how the method ended (no grasp found, updates refused, the grasp
missed or lost, no release pose) or, when it placed the object, what the referee found wrong with the
placement (the task's :data:`~dualmanip.sim.tasks.base.VERDICT_FAILURES`). ``bench --report-only
--failures`` counts the classes per task, setting and method, beside the placement errors measured against the
simulator's truth (:meth:`~dualmanip.sim.env.TaskEnv.score`). :func:`refusal_table` says which feasibility
check refused the initial-grasp candidates, as a share of all refusals per task."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np

from dualmanip.bench.store import EpisodeRow
from dualmanip.interaction.feasibility import CHECKS
from dualmanip.runtime.failures import METHOD_FAILURES, classify
from dualmanip.sim.tasks.base import VERDICT_FAILURES

CLASSES = (
    *dict.fromkeys(c for _, c in METHOD_FAILURES),
    *VERDICT_FAILURES,
    "time limit",
    "crashed",
    "other",
)
SCORES = ("in_hand_error_mm", "release_error_mm", "arm_error_mm", "rest_offset_xy_mm")


def row_class(row: EpisodeRow) -> str:
    """A stored row's class: its own, or (rows stored before classes were) from how the method ended."""
    return row.failure if row.failure or row.success else classify(False, row.method_status)


def failure_table(rows: Sequence[EpisodeRow]) -> str:
    """Markdown: per task, setting and method, the failures by class and the median placement errors (mm)."""
    cells: dict[tuple[str, str, str], list[EpisodeRow]] = {}
    for r in rows:
        cells.setdefault((r.task, r.setting, r.method), []).append(r)
    used = [c for c in CLASSES if any(row_class(r) == c for r in rows)]
    head = ["task", "setting", "method", "ok"] + used + [s.removesuffix("_mm").replace("_", " ") for s in SCORES]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join([":--"] * 3 + [":-:"] * (len(head) - 3)) + "|"]
    for (task, setting, method), rs in sorted(cells.items()):
        n = Counter(row_class(r) for r in rs)
        scores = [[r.scoring[s] for r in rs if s in r.scoring] for s in SCORES]
        med = [f"{np.median(v):.0f}" if v else "—" for v in scores]
        ok = f"{sum(r.success for r in rs)}/{len(rs)}"
        lines.append("| " + " | ".join([task, setting, method, ok] + [str(n[c] or "") for c in used] + med) + " |")
    return "\n".join(lines)


def refusal_table(rows: Sequence[EpisodeRow]) -> str:
    """Markdown: per task, the initial-grasp candidates refused (all methods, all episodes), and the share
    each feasibility check refused as the first to fail; "" when no row recorded any (older stores)."""
    per_task: dict[str, Counter[str]] = {}
    for r in rows:
        per_task.setdefault(r.task, Counter()).update(r.grasp_refusals)
    if not any(per_task.values()):
        return ""
    used = [c for c in CHECKS if any(n[c] for n in per_task.values())]
    used += sorted({c for n in per_task.values() for c in n} - set(CHECKS))
    head = ["task", "refused"] + [c.replace("_", " ") for c in used]
    lines = ["| " + " | ".join(head) + " |", "|:--|" + "|".join([":-:"] * (len(head) - 1)) + "|"]
    for task, n in sorted(per_task.items()):
        total = sum(n.values())
        shares = [f"{100 * n[c] / total:.0f} %" if n[c] else "" for c in used]
        lines.append("| " + " | ".join([task, str(total)] + shares) + " |")
    return "\n".join(lines)
