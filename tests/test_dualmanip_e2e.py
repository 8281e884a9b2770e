"""DualManip end to end on the embedded defaults (slow: a full episode with rendering)."""

import numpy as np
import pytest

from conftest import down_grasp
from dualmanip.methods.registry import get_method
from dualmanip.runtime.episode import run_episode
from dualmanip.sim.env import EnvConfig, TaskEnv


@pytest.mark.slow
def test_dualmanip_completes_block_placement_static():
    env = TaskEnv("block-placement", "static", EnvConfig())
    result = run_episode(env, get_method("dualmanip"), 0)
    env.close()
    assert result.success, result.reason
    assert result.geometric_updates > 0
    # Nothing moves in the static setting: every update finds the scene unchanged since the grasp was approved
    # and re-checks that grasp on the frame, so no fresh correspondence runs and no adaptation latency is
    # recorded (the paper's latency is that of an adaptation to a change).
    assert result.adaptation_latency_median_ms is None


def test_deadband_treats_small_moves_and_the_180_degree_twin_as_the_same_grasp(rng):
    from dualmanip.interaction.feasibility import symmetric_twin
    from dualmanip.methods.rules import within_deadband

    T = down_grasp(0.5, 0.1, 0.05, 0.3)
    near = T.copy()
    near[:3, 3] += [0.005, -0.004, 0.0]
    far = T.copy()
    far[:3, 3] += [0.02, 0.0, 0.0]
    turned = down_grasp(0.5, 0.1, 0.05, 0.3 + np.deg2rad(20))
    assert within_deadband(near, T, 0.012, np.deg2rad(12))
    assert within_deadband(symmetric_twin(T), T, 0.012, np.deg2rad(12))
    assert not within_deadband(far, T, 0.012, np.deg2rad(12))
    assert not within_deadband(turned, T, 0.012, np.deg2rad(12))


def test_unchanged_scene_check_accepts_an_occluded_subset_and_rejects_a_moved_object(rng):
    from scipy.spatial import cKDTree

    from dualmanip.methods.rules import unchanged_since

    ref = rng.uniform(-0.04, 0.04, (2000, 3)) + [0.5, 0.1, 0.03]
    tree = cKDTree(ref)
    noisy_subset = ref[ref[:, 0] < 0.5] + rng.normal(0, 0.001, (int((ref[:, 0] < 0.5).sum()), 3))
    assert unchanged_since(tree, noisy_subset, 0.008, 0.9)
    assert not unchanged_since(tree, ref + [0.03, 0.0, 0.0], 0.008, 0.9)  # moved 3 cm
    assert not unchanged_since(None, ref, 0.008, 0.9)  # no fresh approval yet
    assert not unchanged_since(tree, np.empty((0, 3)), 0.008, 0.9)  # nothing seen is not "unchanged"
