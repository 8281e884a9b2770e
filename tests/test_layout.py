"""Layout sampling re-samples until valid and says so when it cannot."""

import numpy as np
import pytest

from dualmanip.sim.tasks.common import REACH_X_M, REACH_Y_M, LayoutError, in_reach, sample_separated


def test_sampled_positions_are_separated_and_in_reach():
    rng = np.random.default_rng(0)
    for _ in range(50):
        pts = sample_separated(rng, 3, 0.2, margin_m=0.03)
        assert all(in_reach(p, 0.03) for p in pts)
        assert min(np.linalg.norm(pts[i] - pts[j]) for i in range(3) for j in range(i + 1, 3)) >= 0.2


def test_impossible_layout_is_an_error_not_a_silent_overlap():
    span = np.hypot(REACH_X_M[1] - REACH_X_M[0], REACH_Y_M[1] - REACH_Y_M[0])
    with pytest.raises(LayoutError, match="no layout"):
        sample_separated(np.random.default_rng(0), 2, span + 0.1, tries=50)
