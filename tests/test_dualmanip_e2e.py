"""DualManip end to end on the embedded defaults (slow: a full episode with rendering)."""

import pytest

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
    assert result.adaptation_latency_median_ms is not None
