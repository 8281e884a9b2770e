"""Contract over every registered method (DualManip and the baselines), dm_control style: each one builds,
runs a short episode on the shared backend without raising, reports sane statistics, and never steps the
pick primitive towards a grasp the gate did not approve."""

import numpy as np
import pytest

from conftest import TEST_PROFILE
from dualmanip.interaction.feasibility import symmetric_twin
from dualmanip.methods.registry import METHODS, get_method
from dualmanip.robot.pick import PickPrimitive
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.episode import run_episode
from dualmanip.runtime.method import LatencyPolicy
from dualmanip.sim.cell import SimCell
from dualmanip.sim.env import EnvConfig, TaskEnv

# Short and cheap: 2 s of simulated time, camera frames at 4 Hz, 0.5 s model calls (both profiles).
FAST_ENV = EnvConfig(rates=Rates(camera_hz=4.0), max_episode_s=2.0)
CALL_S = 0.5
# Modelled latency (a fixed test profile): each episode is the same whatever the machine's load.
FAST_LATENCY = LatencyPolicy(
    vlm_call_s=CALL_S, local_vlm_call_s=CALL_S, mode="modelled", profile_path=str(TEST_PROFILE)
)


def test_every_paper_method_is_registered():
    assert {"dualmanip", "rekep", "omnimanip", "clea", "clea-qwen", "open-loop"} <= set(METHODS)


@pytest.mark.parametrize("name", sorted(METHODS))
def test_method_runs_an_episode_and_pursues_only_approved_grasps(name, monkeypatch):
    stepped: list[np.ndarray] = []  # every grasp pose the pick primitive was driven towards
    step = PickPrimitive.step

    def recording_step(self, *args, **kwargs):
        stepped.append(np.array(self.T_world_grasp))
        return step(self, *args, **kwargs)

    monkeypatch.setattr(PickPrimitive, "step", recording_step)
    method = get_method(name)
    assert method.name == name
    seen: list[object] = []  # the geom-id images of every frame the method was handed (a real camera has none)
    method_step = method.step

    def watching_step(obs):
        seen.extend(f.segmentation for f in obs.frames.values())
        return method_step(obs)

    monkeypatch.setattr(method, "step", watching_step)
    result = run_episode(TaskEnv("block-placement", "static", FAST_ENV), method, 0, latency=FAST_LATENCY, settle_s=0.2)

    assert result.reason and result.method_status
    st = method.stats
    assert st.geometric_updates >= 0 and st.replans >= 0 and st.rejected_grasps >= 0
    lat = np.asarray(st.adaptation_latency_s, float)
    assert np.all(np.isfinite(lat)) and np.all(lat >= 0)
    if name.startswith("clea"):
        # a verification and a re-plan call, half the declared cycle each: at least one cycle per adaptation
        assert np.all(lat >= CALL_S - 1e-9), method.events
    gate = method.gate  # type: ignore[attr-defined]
    approved = [r.T_world_grasp for r in gate.log if r.approved]
    assert approved, f"{name}: the gate approved nothing in a static scene ({[r.reasons for r in gate.log][:3]})"
    assert st.rejected_grasps <= len(gate.log) + st.geometric_updates
    for T in stepped:  # pursued ⇒ approved (the gate may hand back the pose's 180° twin)
        assert any(np.allclose(T, A, atol=1e-6) or np.allclose(T, symmetric_twin(A), atol=1e-6) for A in approved)
    assert stepped, f"{name}: the arm never moved towards a grasp"
    assert seen and all(ids is None for ids in seen), f"{name} was handed the simulator's geom ids"


def test_every_method_shares_one_interaction_setting_and_the_old_ones_can_be_asked_for():
    from dualmanip.errors import UnknownNameError
    from dualmanip.methods.registry import INTERACTION

    shared = {n: get_method(n).config for n in METHODS}  # type: ignore[attr-defined]
    assert all(c == INTERACTION for n, c in shared.items() if n != "open-loop")
    assert shared["open-loop"].max_replans == 0  # the only difference: open loop never re-plans
    old = get_method("rekep", interaction="per-method").config  # type: ignore[attr-defined]
    assert old.failures_to_replan == 4 and not old.unchanged and old.blind_points == 0
    assert get_method("dualmanip", interaction="per-method").config == INTERACTION  # type: ignore[attr-defined]
    with pytest.raises(UnknownNameError, match="per-method"):
        get_method("rekep", interaction="permethod")


def test_the_oracle_segments_a_frame_a_method_kept_from_long_ago_and_forgets_it_with_the_frame():
    import gc

    from dualmanip.sim.cell import SimCell

    cell = SimCell(TaskEnv("block-placement", "static", EnvConfig(rates=Rates(camera_hz=10.0))))
    try:
        first = cell.reset(0).frames["fixed"]
        for _ in range(300):  # 3 s: 30 newer frames of each camera
            cell.step(None)
        mask = cell.segmenter.segment(first, "block fish")
        assert mask.mask.any(), "the plan's first frame could no longer be segmented"
        held = len(cell._ids)
        del first, mask
        gc.collect()
        assert len(cell._ids) < held and len(cell._ids) <= 2  # only the frames still held (the last of each)
    finally:
        cell.close()


@pytest.mark.parametrize("name", sorted(METHODS))
def test_a_plan_that_arrives_after_many_frames_runs_on(name):
    """The first plan takes longer than many camera periods (as the paper's 6.4 s does): a method that
    segments the plan's own frame then must still be able to."""
    slow = LatencyPolicy(vlm_call_s=2.0, local_vlm_call_s=2.0, mode="modelled", profile_path=str(TEST_PROFILE))
    env = TaskEnv("block-placement", "static", EnvConfig(rates=Rates(camera_hz=10.0), max_episode_s=3.0))
    result = run_episode(env, get_method(name), 0, latency=slow, settle_s=0.0)
    assert not result.reason.startswith("crashed"), result.reason


@pytest.mark.parametrize("name", sorted(METHODS))
def test_deferred_frames_leave_every_method_s_episode_unchanged(name):
    """Frames drawn only when read (the sequenced default) give the same episode, field by field, as
    drawing every frame; on the snake, whose DualManip read-out fits colours."""
    env_cfg = EnvConfig(rates=Rates(camera_hz=10.0), max_episode_s=2.0)
    results = []
    for defer in (False, True):
        env = TaskEnv("snake-placement", "continuous", env_cfg)
        cell = SimCell(env, defer_frames=defer)
        r = run_episode(cell, get_method(name), 1, latency=FAST_LATENCY, settle_s=0.2).to_dict()
        r.pop("wall_time_s")
        results.append(r)
        env.close()
    assert results[0] == results[1]
