"""Bad input at the episode level, for every registered method: the object out of view (the segmenter finds
nothing), and a planner that times out. Each ends the episode with a clear reason; nothing raises."""

import numpy as np
import pytest

from conftest import TEST_PROFILE
from dualmanip.errors import VLMTimeoutError
from dualmanip.methods.registry import METHODS, get_method
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.episode import run_episode
from dualmanip.runtime.method import LatencyPolicy
from dualmanip.semantic.segmentation import Mask
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.oracle_segmenter import OracleSegmenter

FAST_ENV = EnvConfig(rates=Rates(camera_hz=4.0), max_episode_s=3.0)
# Modelled latency (a fixed test profile): each episode is the same whatever the machine's load.
FAST_LATENCY = LatencyPolicy(vlm_call_s=0.5, local_vlm_call_s=0.5, mode="modelled", profile_path=str(TEST_PROFILE))


class _TimingOut:
    name = "timing-out"

    def plan(self, instruction, catalogue, images=()):
        raise VLMTimeoutError("the model endpoint did not answer within 30 s")


@pytest.mark.parametrize("name", sorted(METHODS))
def test_a_planner_that_times_out_ends_the_episode_with_the_reason(name, monkeypatch):
    monkeypatch.setattr("dualmanip.semantic.planner.get_planner", lambda _name, **_kw: _TimingOut())
    method = get_method(name)
    r = run_episode(TaskEnv("block-placement", "static", FAST_ENV), method, 0, latency=FAST_LATENCY, settle_s=0.1)
    assert not r.success and "planner failed" in r.reason and "did not answer" in r.reason
    assert method.done


@pytest.mark.parametrize("name", ["dualmanip", "omnimanip"])
def test_an_object_out_of_view_ends_the_episode_with_the_reason_and_commands_nothing_unchecked(name, monkeypatch):
    def blind(self, frame, prompt):  # every mask empty: the object is nowhere in view
        return Mask(frame.camera, np.zeros(frame.depth_m.shape, bool), 0.0, prompt)

    monkeypatch.setattr(OracleSegmenter, "segment", blind)
    method = get_method(name)
    r = run_episode(TaskEnv("block-placement", "static", FAST_ENV), method, 0, latency=FAST_LATENCY, settle_s=0.1)
    assert not r.success
    assert "not visible" in r.reason or "no feasible grasp" in r.reason or "semantic path failed" in " ".join(r.notes)
    assert not method.gate.log or not any(rec.approved for rec in method.gate.log)  # type: ignore[attr-defined]


@pytest.mark.parametrize("name", sorted(METHODS))
def test_a_semantic_path_that_finds_no_grasp_is_asked_again_by_every_method_that_may_replan(name, monkeypatch):
    """The shared grasp initialisation gets the same retry everywhere: the first semantic result has no
    feasible grasp, so the method backs off and asks again (Open-loop, which never re-plans, ends instead)."""
    import dualmanip.methods.interaction as interaction
    from dualmanip.methods.semantic_job import SemanticFailure, initial_grasp

    calls = []

    def first_fails(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise SemanticFailure("no feasible grasp among 48 candidates (injected)")
        return initial_grasp(*args, **kwargs)

    monkeypatch.setattr(interaction, "initial_grasp", first_fails)
    method = get_method(name)
    env = EnvConfig(rates=Rates(camera_hz=4.0), max_episode_s=6.0)
    r = run_episode(TaskEnv("block-placement", "static", env), method, 0, latency=FAST_LATENCY, settle_s=0.1)
    if name == "open-loop":
        assert len(calls) == 1 and "no feasible grasp" in r.reason
    else:
        assert len(calls) >= 2, r.notes  # CLEA may also re-plan after its own verification
        assert method.stats.replans >= 1


@pytest.mark.parametrize("name", ["dualmanip", "rekep", "omnimanip"])
def test_a_tracker_backs_off_before_it_replans_after_lost_updates(name, monkeypatch):
    """Lost tracking on every frame: the re-plan looks at the scene from the ready posture. (The scene is
    static, so the unchanged-scene rule is switched off: it would re-check the grasp without tracking.)"""
    from dataclasses import replace

    import dualmanip.methods.interaction as base
    from dualmanip.methods.adapter import Lost

    backed_off = []
    real = base.back_off_steps

    def recording(*args, **kwargs):
        backed_off.append(args[1])
        return (yield from real(*args, **kwargs))

    monkeypatch.setattr(base, "back_off_steps", recording)
    method = get_method(name)
    method.config = replace(method.config, unchanged=False, failures_to_replan=4)
    monkeypatch.setattr(type(method.adapter), "adapt", lambda self, obs, T: Lost("injected"))
    env = EnvConfig(rates=Rates(camera_hz=4.0), max_episode_s=9.0)
    run_episode(TaskEnv("block-placement", "static", env), method, 0, latency=FAST_LATENCY, settle_s=0.1)
    assert method.stats.replans >= 1 and len(backed_off) >= 1, method.stats.notes
    assert any("replanning: lost or infeasible updates" in n for n in method.stats.notes)
