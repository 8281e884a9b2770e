"""Two result stores side by side, seed by seed (``dualmanip compare A B``).

Episodes are paired by (task, setting, method, seed), so two revisions or two configurations are compared
on the same scenes and the same changes. Per cell: the successes of each, the discordant pairs (a success
in one and a failure in the other) and the exact two-sided sign-test p-value on them (McNemar's exact
test): with paired seeds the concordant pairs say nothing about which is better. Under ``--latency
modelled`` two runs of one revision give identical rows; :func:`row_differences` lists the fields in
which paired rows differ, wall-clock fields aside, which is how a refactor is checked to have kept
behaviour. :func:`one_method` pairs two methods instead (``compare STORE --method A --against B``): the
same scenes, one method against another.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from math import comb

from dualmanip.bench.store import EpisodeRow

WALL_FIELDS = ("wall_time_s", "finished_at", "git_rev")


def sign_test_p(wins_a: int, wins_b: int) -> float:
    """Exact two-sided binomial p-value of ``wins_a`` against ``wins_b`` discordant pairs at p = 1/2."""
    n = wins_a + wins_b
    if n == 0:
        return 1.0
    k = min(wins_a, wins_b)
    return min(1.0, 2 * sum(comb(n, i) for i in range(k + 1)) / 2**n)


@dataclass(frozen=True)
class CellComparison:
    task: str
    setting: str
    method: str
    pairs: int
    successes_a: int
    successes_b: int
    only_a: int  # pairs where A succeeded and B did not
    only_b: int
    p_value: float


def compare_cells(rows_a: Iterable[EpisodeRow], rows_b: Iterable[EpisodeRow]) -> list[CellComparison]:
    """Per (task, setting, method) cell, over the seeds both stores hold."""
    a = {r.key: r for r in rows_a}
    b = {r.key: r for r in rows_b}
    cells: dict[tuple[str, str, str], list[tuple[bool, bool]]] = defaultdict(list)
    for key in sorted(a.keys() & b.keys()):
        cells[key[:3]].append((a[key].success, b[key].success))
    out = []
    for (task, setting, method), pairs in sorted(cells.items()):
        only_a = sum(x and not y for x, y in pairs)
        only_b = sum(y and not x for x, y in pairs)
        out.append(
            CellComparison(
                task,
                setting,
                method,
                len(pairs),
                sum(x for x, _ in pairs),
                sum(y for _, y in pairs),
                only_a,
                only_b,
                sign_test_p(only_a, only_b),
            )
        )
    return out


def one_method(rows: Iterable[EpisodeRow], method: str, label: str) -> list[EpisodeRow]:
    """The rows of ``method``, relabelled ``label`` so that another method's rows pair with them by scene."""
    return [replace(r, method=label) for r in rows if r.method == method]


def row_differences(
    rows_a: Iterable[EpisodeRow], rows_b: Iterable[EpisodeRow], *, ignore: Sequence[str] = WALL_FIELDS
) -> dict[tuple[str, str, str, int], list[str]]:
    """For every paired key whose rows differ: the fields that differ (``ignore``d fields aside)."""
    a = {r.key: asdict(r) for r in rows_a}
    b = {r.key: asdict(r) for r in rows_b}
    out = {}
    for key in sorted(a.keys() & b.keys()):
        diff = [f for f in a[key] if f not in ignore and a[key][f] != b[key][f]]
        if diff:
            out[key] = diff
    return out


def render(cells: Sequence[CellComparison], label_a: str, label_b: str) -> str:
    lines = [
        f"{'task':<17} {'setting':<14} {'method':<10} {'pairs':>5} {label_a[:10]:>10} {label_b[:10]:>10} "
        f"{'only A':>6} {'only B':>6} {'p':>6}"
    ]
    for c in cells:
        lines.append(
            f"{c.task:<17} {c.setting:<14} {c.method:<10} {c.pairs:>5} {c.successes_a:>10} {c.successes_b:>10} "
            f"{c.only_a:>6} {c.only_b:>6} {c.p_value:>6.3f}"
        )
    tot_a, tot_b = sum(c.only_a for c in cells), sum(c.only_b for c in cells)
    lines.append(
        f"all cells: {sum(c.successes_a for c in cells)} against {sum(c.successes_b for c in cells)} successes "
        f"of {sum(c.pairs for c in cells)} pairs; discordant {tot_a} / {tot_b}, sign test p = {sign_test_p(tot_a, tot_b):.3f}"
    )
    return "\n".join(lines)
