"""Paired comparisons: two stores seed by seed, or two methods of one store scene by scene."""

from __future__ import annotations

import pytest

from dualmanip.bench.compare import compare_cells, one_method, sign_test_p
from test_bench import _row


def test_sign_test_is_exact_and_two_sided():
    assert sign_test_p(0, 0) == 1.0
    assert sign_test_p(5, 0) == pytest.approx(2 / 32)
    assert sign_test_p(4, 2) == pytest.approx(sign_test_p(2, 4)) == pytest.approx(0.6875)


def test_revisions_pair_by_task_setting_method_and_seed_only():
    a = [_row(seed=s, success=s < 3) for s in range(5)]
    b = [_row(seed=s, success=s > 0) for s in range(1, 6)]  # seed 0 only in A, seed 5 only in B
    (cell,) = compare_cells(a, b)
    assert cell.pairs == 4 and (cell.only_a, cell.only_b) == (0, 2)  # seeds 3 and 4 succeed in B alone


def test_two_methods_of_one_store_pair_scene_by_scene():
    rows = [_row(method="dualmanip", seed=s, success=True) for s in range(4)]
    rows += [_row(method="omnimanip", seed=s, success=s % 2 == 0) for s in range(4)]
    rows += [_row(method="rekep", seed=s, success=False) for s in range(4)]
    pair = "dualmanip/omnimanip"
    (cell,) = compare_cells(one_method(rows, "dualmanip", pair), one_method(rows, "omnimanip", pair))
    assert cell.method == pair and cell.pairs == 4
    assert (cell.successes_a, cell.successes_b, cell.only_a, cell.only_b) == (4, 2, 2, 0)
