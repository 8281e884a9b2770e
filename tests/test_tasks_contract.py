"""Contract over every registered task x setting (dm_control / mujoco_playground style)."""

import mujoco
import numpy as np
import pytest

from dualmanip.errors import UnknownNameError
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.tasks.base import SETTINGS
from dualmanip.sim.tasks.registry import all_task_names, get_task

TASK_NAMES = all_task_names()
CASES = [(t, s) for t in TASK_NAMES for s in SETTINGS]
NO_RENDER = EnvConfig(render=False)


def _run(
    task: str, setting: str, seed: int, seconds: float, *, change_at_s: float | None = None
) -> tuple[TaskEnv, list[np.ndarray]]:
    env = TaskEnv(task, setting, NO_RENDER)
    env.reset(seed)
    if change_at_s is not None:
        env.perturber.start_at(change_at_s)  # no method here approves a grasp: the change comes on the clock
    states = [env.sim.state()]
    for _ in range(int(seconds / env.sim.rates.control_dt_s)):
        obs, _, _, _, _ = env.step(None)
        assert np.all(np.isfinite(obs.proprio.q_rad))
    states.append(env.sim.state())
    return env, states


def test_all_six_paper_tasks_are_registered():
    assert set(TASK_NAMES) == {
        "snake-placement",
        "toy-positioning",
        "block-placement",
        "ram-insertion",
        "gpu-insertion",
        "fan-placement",
    }


@pytest.mark.parametrize(("task", "setting"), CASES)
def test_task_builds_resets_steps_and_perturbs_only_when_dynamic(task, setting):
    # The change scheduled at 1 s: 4 s cover the single change and several seconds of continuous motion.
    env, states = _run(task, setting, seed=3, seconds=4.0, change_at_s=1.0)
    assert all(np.all(np.isfinite(s)) for s in states)
    if setting == "static":
        assert not env.perturber.happened
        assert env.perturber.events == []
    else:
        assert env.perturber.happened, f"{setting}: the perturbation never started"
    assert env.success().reason  # the referee always explains itself


@pytest.mark.parametrize("task", TASK_NAMES)
def test_equal_seeds_equal_states_different_seeds_differ(task):
    a = TaskEnv(task, "single-change", NO_RENDER)
    b = TaskEnv(task, "single-change", NO_RENDER)
    a.reset(5)
    b.reset(5)
    for _ in range(150):
        a.step(None)
        b.step(None)
    assert np.array_equal(a.sim.state(), b.sim.state())
    assert a.plan == b.plan
    c = TaskEnv(task, "single-change", NO_RENDER)
    c.reset(6)
    root = get_task(task).catalogue().get(get_task(task).active_object).root_body
    pa = a.layout.poses[root][:3, 3]
    pc = c.layout.poses[root][:3, 3]
    assert np.linalg.norm(pa - pc) > 1e-3, "different seeds should lay the scene out differently"
    assert a.plan != c.plan


@pytest.mark.parametrize("task", TASK_NAMES)
def test_layouts_keep_objects_apart_and_in_reach(task):
    t = get_task(task)
    for seed in range(20):
        layout = t.sample_layout(np.random.default_rng([seed, 0]), seed)
        for T in layout.poses.values():
            assert 0.25 < T[0, 3] < 0.95 and abs(T[1, 3]) < 0.5
            assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_catalogue_names_resolve_to_model_bodies(task):
    env = TaskEnv(task, "static", NO_RENDER)
    env.reset(0)
    cat = env.task.catalogue()
    assert cat.get(env.task.active_object).manipulable
    for obj in cat.objects:
        assert cat.get(obj.name) is obj
        for alias in obj.aliases:
            assert cat.get(alias.upper()) is obj  # case-insensitive
        for b in (*obj.bodies, *[rb for r in obj.regions for rb in r.bodies]):
            assert mujoco.mj_name2id(env.sim.model, mujoco.mjtObj.mjOBJ_BODY, b) >= 0, b
    with pytest.raises(UnknownNameError, match="Did you mean"):
        cat.get(env.task.active_object + "x")


def test_unknown_task_and_setting_names_suggest_the_right_one():
    with pytest.raises(UnknownNameError, match="Did you mean 'snake-placement'"):
        get_task("snake-placment")
    with pytest.raises(UnknownNameError, match="Did you mean 'continuous'"):
        TaskEnv("block-placement", "continous", NO_RENDER)


def test_a_layout_that_leaves_no_valid_change_is_drawn_again():
    """Seed 1000's first snake layout admits no continuous bend within reach: the episode gets the next
    layout of the same stream, and a seed whose first layout is fine keeps it."""
    from dualmanip.sim.env import _seed_streams
    from dualmanip.sim.tasks.common import LayoutError

    task = get_task("snake-placement")
    env = TaskEnv(task, "continuous", EnvConfig(render=False))
    first = task.sample_layout(_seed_streams(1000)[0], 1000)
    with pytest.raises(LayoutError):
        task.perturbation("continuous", _seed_streams(1000)[1], first)
    env.reset(1000)
    assert any(not np.allclose(env.layout.poses[b], first.poses[b]) for b in first.poses)
    env.reset(0)
    first0 = task.sample_layout(_seed_streams(0)[0], 0)
    assert all(np.allclose(env.layout.poses[b], first0.poses[b]) for b in first0.poses)
    env.close()
