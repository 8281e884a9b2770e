"""The change during execution: a dynamic setting's change waits for the first approved grasp, and every
episode reports its timeline."""

import numpy as np
import pytest

from conftest import TEST_PROFILE
from dualmanip.bench.grid import DYNAMIC_SETTINGS, tasks_by_category
from dualmanip.methods.registry import get_method
from dualmanip.runtime.episode import run_episode
from dualmanip.runtime.method import LatencyPolicy
from dualmanip.runtime.timeline import Timeline
from dualmanip.sim.env import EnvConfig, TaskEnv

GENERAL = tasks_by_category()["general"]


@pytest.mark.parametrize("setting", DYNAMIC_SETTINGS)
@pytest.mark.parametrize("task", GENERAL)
def test_no_change_before_an_approved_grasp_and_one_as_soon_as_the_arm_sets_off(task, setting):
    env = TaskEnv(task, setting, EnvConfig(render=False))
    env.reset(0)
    timeline = Timeline()
    env.attach(timeline)
    for _ in range(300):  # 3 s with no plan: nothing happens, whatever the clock says
        env.step(None)
    assert not env.perturber.happened and timeline.change_started_s is None
    tcp = env.io.proprio().T_world_tcp
    # The arm is committed to a grasp where it already is (its whole way covered): the change starts.
    timeline.mark("first_grasp_approved", env.sim.time_s, tcp)
    env.step(None)
    env.step(None)
    assert env.perturber.happened and timeline.change_started_s >= timeline.first_grasp_approved_s
    env.close()


def test_a_timeline_marks_each_milestone_once_and_tells_its_listeners():
    heard = []
    t = Timeline()
    t.subscribe(lambda name, time_s, T: heard.append((name, time_s, T is None)))
    t.mark("plan_ready", 1.0)
    t.mark("plan_ready", 2.0)
    t.mark("first_grasp_approved", 3.0, np.eye(4))
    assert t.plan_ready_s == 1.0 and heard == [("plan_ready", 1.0, True), ("first_grasp_approved", 3.0, False)]
    assert set(t.to_dict()) == {
        "plan_ready_s",
        "first_grasp_approved_s",
        "approach_started_s",
        "change_started_s",
        "change_ended_s",
        "grasped_s",
        "released_s",
        "insertion_blocked_s",
        "lost_s",
    }
    with pytest.raises(KeyError):
        t.mark("lunch", 4.0)


@pytest.mark.slow
@pytest.mark.parametrize("setting", DYNAMIC_SETTINGS)
@pytest.mark.parametrize("task", GENERAL)
def test_in_an_episode_the_change_starts_after_the_first_approved_grasp(task, setting):
    latency = LatencyPolicy(mode="modelled", profile_path=str(TEST_PROFILE))
    r = run_episode(TaskEnv(task, setting, EnvConfig()), get_method("open-loop"), 1, latency=latency, settle_s=0.5)
    tl = r.timeline
    assert tl["plan_ready_s"] is not None and tl["plan_ready_s"] >= 6.376 - 1e-6, r.notes
    assert tl["first_grasp_approved_s"] is not None and tl["first_grasp_approved_s"] >= tl["plan_ready_s"]
    assert tl["change_started_s"] is not None, r.perturbation_events
    assert tl["change_started_s"] >= tl["first_grasp_approved_s"]
    if tl["grasped_s"] is not None and setting == "continuous":
        assert tl["change_ended_s"] is not None and tl["change_ended_s"] <= tl["grasped_s"] + 0.011
