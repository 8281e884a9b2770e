"""Charging computation to simulated time: metered work, latency profiles, and reproducible episodes."""

import json

import numpy as np
import pytest

import dualmanip.runtime.latency as latency_mod
from conftest import TEST_PROFILE
from dualmanip.errors import ConfigError
from dualmanip.methods.registry import get_method
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.episode import run_episode
from dualmanip.runtime.latency import LatencyModel, LatencyProfile, WorkItem, WorkMeter, collect_work, default_profile
from dualmanip.runtime.method import LatencyPolicy
from dualmanip.sim.env import EnvConfig, TaskEnv

WALL_FIELDS = ("wall_time_s",)


def test_nested_work_is_charged_once_each(monkeypatch):
    clock = [0.0]  # a fake wall clock: the test advances it, so no real timing is involved
    monkeypatch.setattr(latency_mod.time, "perf_counter", lambda: clock[0])
    m = WorkMeter("fish")
    with collect_work() as seen, m.work("outer") as w:
        clock[0] += 0.02
        with m.work("segmentation"):
            clock[0] += 0.03
        w.kind = "outer.renamed"
    kinds = dict((i.kind, i.wall_s) for i in m.items)
    assert [i.kind for i in seen] == list(kinds) == ["segmentation", "outer.renamed"]
    assert kinds["segmentation"] == pytest.approx(0.03)
    assert kinds["outer.renamed"] == pytest.approx(0.02)  # the inner 30 ms is not the outer block's
    assert m.wall_s == pytest.approx(0.05)


def test_a_profile_takes_medians_per_object_and_pooled_and_says_what_is_missing():
    items = [WorkItem("warm", "fish", s) for s in (0.01, 0.02, 0.9)] + [WorkItem("warm", "toy", 0.05)]
    p = LatencyProfile.from_items(items)
    assert p.cost_s("fish", "warm") == pytest.approx(0.02)  # the median: one slow outlier does not count
    assert p.cost_s("snake", "warm") == pytest.approx(0.035)  # an unseen object: the kind pooled
    with pytest.raises(ConfigError, match="no cost for 'search'"):
        p.cost_s("fish", "search")
    assert p.charge_s([WorkItem("warm", "fish", 5.0), WorkItem("warm", "toy", 0.0)]) == pytest.approx(0.07)


def test_profiles_round_trip_and_bad_files_are_config_errors(tmp_path):
    p = LatencyProfile({"*/a": 0.1, "fish/a": 0.2}, machine="m", revision="r")
    q = LatencyProfile.load(p.save(tmp_path / "p.json"))
    assert q.costs_s == p.costs_s and q.digest == p.digest and q.machine == "m"
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "other.json").write_text(json.dumps({"schema": "x"}))
    for name in ("bad.json", "other.json", "missing.json"):
        with pytest.raises(ConfigError):
            LatencyProfile.load(tmp_path / name)
    with pytest.raises(ConfigError):
        LatencyProfile({"no-slash": 0.1})
    with pytest.raises(ConfigError):
        LatencyProfile({"*/a": float("nan")})


def test_measured_charges_wall_time_and_modelled_charges_the_profile():
    m = WorkMeter("fish")
    m.items.append(WorkItem("segmentation", "fish", 0.5))
    assert LatencyModel("measured").charge_s(m) == 0.5
    prof = LatencyProfile({"*/segmentation": 0.002})
    assert LatencyModel("modelled", prof).charge_s(m) == 0.002
    with pytest.raises(ConfigError):
        LatencyModel("fastest")  # type: ignore[arg-type]


def test_the_shipped_profile_prices_every_kind_the_methods_do():
    prof = default_profile()
    test_kinds = {k.split("/", 1)[1] for k in json.loads(TEST_PROFILE.read_text())["costs_s"]}
    shipped = {k.split("/", 1)[1] for k in prof.costs_s}
    assert prof.machine and shipped >= test_kinds - {"dualmanip.adapt"}, sorted(test_kinds - shipped)


def _short(method: str, task: str, setting: str) -> dict:
    latency = LatencyPolicy(vlm_call_s=0.5, local_vlm_call_s=0.5, mode="modelled", profile_path=str(TEST_PROFILE))
    env = TaskEnv(task, setting, EnvConfig(rates=Rates(camera_hz=5.0), max_episode_s=4.0))
    r = run_episode(env, get_method(method), 3, latency=latency, settle_s=0.1).to_dict()
    env.close()
    return {k: v for k, v in r.items() if k not in WALL_FIELDS}


@pytest.mark.parametrize("method", ["dualmanip", "clea"])
def test_a_modelled_episode_run_twice_gives_the_same_row(method):
    a = _short(method, "toy-positioning", "continuous")
    # Load the machine between the two runs: under `modelled` that must change nothing.
    np.linalg.eigh(np.random.default_rng(0).normal(size=(300, 300)))
    b = _short(method, "toy-positioning", "continuous")
    assert a == b
    assert a["adaptations"] and a["latency"]["mode"] == "modelled"
