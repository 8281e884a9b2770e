"""Failure classes and placement errors: every failed verdict of every task names its class, a method's
end maps to one, and the simulator's placement errors measure what they say."""

import ast
import inspect
from pathlib import Path

import numpy as np
import pytest

from dualmanip.bench.failures import CLASSES, failure_table, refusal_table
from dualmanip.bench.paper import comparison_table, paper_successes, verdict
from dualmanip.bench.store import EpisodeRow
from dualmanip.runtime.failures import METHOD_FAILURES, classify
from dualmanip.runtime.timeline import Timeline
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.tasks.base import VERDICT_FAILURES
from dualmanip.sim.tasks.base import SuccessResult as VerdictBase


def _failed_verdicts(module_source: str) -> list[ast.Call]:
    calls = []
    for node in ast.walk(ast.parse(module_source)):
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "SuccessResult":
            first = node.args[0] if node.args else None
            if not (isinstance(first, ast.Constant) and first.value is True):
                calls.append(node)
    return calls


def _classes_named(node: ast.expr) -> set[object]:
    if isinstance(node, ast.Constant):
        return {node.value}
    if isinstance(node, ast.IfExp):
        return _classes_named(node.body) | _classes_named(node.orelse)
    return {None}


TASK_SOURCES = sorted(Path(inspect.getfile(VerdictBase)).parent.glob("*.py"))


@pytest.mark.parametrize("path", TASK_SOURCES, ids=lambda p: p.name)
def test_every_failed_verdict_names_a_class(path):
    for call in _failed_verdicts(path.read_text()):
        assert len(call.args) == 3, f"{path.name}: a failed verdict without a class (line {call.lineno})"
        assert _classes_named(call.args[2]) <= set(VERDICT_FAILURES), f"{path.name}: line {call.lineno}"


@pytest.mark.parametrize(
    "status, verdict, expected",
    [
        ("semantic path produced no feasible grasp", "placement off", "no grasp found"),
        ("gave up after 3 replans (lost or infeasible updates)", "placement off", "updates refused"),
        ("gave up after 3 replans (object lost during the carry: fingers closed)", "", "grasp lost"),
        ("gave up after 3 replans (gripper closed on nothing)", "", "grasp missed"),
        ("no release pose: no feasible release pose (constraints satisfied: False)", "", "no release pose"),
        ("place failed: lower did not converge in 8 s", "", "place failed"),
        ("finished", "seated short", "seated short"),
        ("finished", "", "other"),
        ("episode time limit", "", "time limit"),
        ("crashed", "", "crashed"),
    ],
)
def test_how_a_method_ended_comes_before_the_verdict(status, verdict, expected):
    assert classify(False, status, verdict) == expected
    assert classify(True, status, verdict) == ""


def test_a_grasp_lost_and_never_released_is_a_lost_grasp_wherever_the_object_landed():
    dropped = {"grasped_s": 20.0, "lost_s": 30.0, "released_s": None}
    assert classify(False, "episode time limit", "on the rim", dropped) == "grasp lost"
    placed_later = {"grasped_s": 20.0, "lost_s": 30.0, "released_s": 45.0}
    assert classify(False, "finished", "on the rim", placed_later) == "on the rim"
    never = {"grasped_s": None, "lost_s": None, "released_s": None}
    assert classify(False, "episode time limit", "placement off", never) == "time limit"


def test_every_class_is_listed_once():
    assert len(set(CLASSES)) == len(CLASSES)
    assert {c for _, c in METHOD_FAILURES} | set(VERDICT_FAILURES) <= set(CLASSES)


@pytest.mark.parametrize("milestone", ["released", "insertion_blocked"])
def test_the_release_errors_measure_the_plan_against_the_true_centre(milestone):
    """At the first release, or where a compliant insertion was stopped, and only the first of them."""
    env = TaskEnv("block-placement", "static", EnvConfig(render=False))
    try:
        env.reset(0)
        timeline = Timeline()
        env.attach(timeline)
        T_tcp = env.io.proprio().T_world_tcp
        T_obj = np.eye(4)
        T_obj[:3, 3] = env._object_centre() + np.array([0.0, 0.010, 0.0])  # the plan 10 mm off the centre
        timeline.mark(milestone, 1.0, np.stack([T_tcp, T_obj]))
        later = T_obj.copy()
        later[:3, 3] += 0.05
        timeline.mark("released", 2.0, np.stack([T_tcp, later]))  # a later placement does not count
        s = env.score()
    finally:
        env.close()
    assert s["release_error_mm"] == pytest.approx(10.0, abs=0.05)
    assert s["in_hand_error_mm"] == pytest.approx(10.0, abs=0.05)  # the arm is where it was planned
    assert s["arm_error_mm"] == pytest.approx(0.0, abs=1e-6)
    assert s["rest_offset_xy_mm"] == pytest.approx(10.0, abs=0.05)  # nothing moved since


def _row(method, success, failure, err, task="ram-insertion", refusals=None):
    return EpisodeRow(
        task,
        "static",
        method,
        0,
        success,
        "",
        "finished",
        False,
        1.0,
        1.0,
        0,
        0,
        0,
        [],
        [],
        [],
        [],
        {},
        {},
        {},
        "",
        "x",
        "",
        scoring={"release_error_mm": err},
        failure=failure,
        grasp_refusals=refusals or {},
    )


def test_the_refusal_table_gives_each_check_its_share_of_a_task_s_refusals():
    rows = [
        _row("rekep", False, "no grasp found", 0.0, "toy-positioning", {"table": 3, "reachability": 1}),
        _row("dualmanip", True, "", 0.0, "toy-positioning", {"table": 4}),
        _row("rekep", True, "", 0.0, "block-placement"),
    ]
    text = refusal_table(rows)
    head, _, *body = text.splitlines()
    assert head == "| task | refused | table | reachability |"
    toy = next(x for x in body if "toy-positioning" in x)
    assert "| 8 | 88 % |" in toy and "| 12 % |" in toy  # 7 of 8 by the table check, 1 by reachability
    assert refusal_table([_row("rekep", True, "", 0.0)]) == ""  # a store from before refusals were recorded


def test_the_failure_table_counts_classes_and_errors():
    text = failure_table([_row("rekep", False, "seated short", 7.0), _row("rekep", True, "", 3.0)])
    line = next(x for x in text.splitlines() if "rekep" in x)
    assert "| 1/2 |" in line and "| 1 |" in line and "| 5 |" in line  # one seated short, median 5 mm
    assert "seated short" in text.splitlines()[0]


def test_the_paper_s_tables_are_all_there_and_cells_are_judged_by_the_interval():
    paper = paper_successes()
    assert len(paper) == 6 * 4 + 2 * 3 * 5  # Table I's cells and Table II's
    assert paper[("ram-insertion", "static", "dualmanip")] == 4
    assert paper[("block-placement", "continuous", "dualmanip")] == 9
    assert verdict(12, 15, 12 / 15) == "agrees"
    assert verdict(15, 15, 4 / 15) == "higher here" and verdict(0, 15, 12 / 15) == "lower here"
    rows = [_row("dualmanip", s < 1, "" if s < 1 else "seated short", 2.0) for s in range(15)]
    text = comparison_table(rows)
    line = next(x for x in text.splitlines() if "| RAM Insertion | DualManip (Ours) |" in x)
    assert "| 1/15 |" in line and "| 4/15 |" in line and "agrees" in line and "seated short 14" in line
    assert "| static, assembly | DualManip (Ours) | 6.7 % |" in text
