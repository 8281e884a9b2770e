"""Whole episodes with ``--planner vlm`` against a scripted OpenAI-compatible server on 127.0.0.1.

The server answers each model name from its own script: ``good`` (a valid plan, a little late), ``late``
(past the client's timeout), ``http-error`` (HTTP 500 every time), ``malformed`` (not JSON) and ``unknown``
(a plan naming an object the scene does not have). Every episode runs through the benchmark's executor
into a result store; each ends in a routed fallback or a stated failure, the store keeps every row, and
the arm is driven only towards grasps the gate approved.
"""

import json

import numpy as np
import pytest

from conftest import TEST_PROFILE
from dualmanip.backends import Backends
from dualmanip.bench.executor import run_local
from dualmanip.bench.grid import EpisodeSpec
from dualmanip.bench.store import ResultStore, read_store
from dualmanip.config import RunConfig
from dualmanip.interaction.feasibility import symmetric_twin
from dualmanip.methods.registry import get_method
from dualmanip.robot.pick import PickPrimitive
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.episode import run_episode
from dualmanip.runtime.method import LatencyPolicy
from dualmanip.semantic.embedded_planner import EmbeddedPlanner
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.tasks.registry import get_task
from fake_openai import error, good, serve, slow, text

TASK = get_task("block-placement")
GOOD_PLAN = {
    "stages": [s.model_dump(mode="json") for s in EmbeddedPlanner().plan(TASK.instruction, TASK.catalogue()).stages]
}
UNKNOWN_PLAN = json.loads(json.dumps(GOOD_PLAN).replace("block fish", "banana"))
DELAY_S = 0.8  # the good server's answer time, longer than the declared call (0.5 s): charged as measured
SCRIPT = {
    "good": slow(DELAY_S, GOOD_PLAN),
    "late": slow(5.0, GOOD_PLAN),
    "http-error": error(500, "overloaded"),
    "malformed": text("Sure! {stages: [grasp the fish"),
    "unknown": good(UNKNOWN_PLAN),
}
EXPECTED = {  # the stated failure of each scripted model (the good one fails for no such reason)
    "late": "did not answer within",
    "http-error": "HTTP 500",
    "malformed": "planner failed",
    "unknown": "banana",
}
ENV = EnvConfig(rates=Rates(camera_hz=4.0), max_episode_s=4.0)
LATENCY = LatencyPolicy(vlm_call_s=0.5, local_vlm_call_s=0.5, mode="modelled", profile_path=str(TEST_PROFILE))


@pytest.fixture(scope="module")
def server():
    with serve() as srv:
        srv.script = [error(404, "no such model")]
        srv.by_model = dict(SCRIPT)
        yield srv


def backends(srv, model: str) -> Backends:
    return Backends(planner="vlm", vlm_url=srv.base_url, vlm_model=model, vlm_timeout_s=1.5, vlm_max_retries=1)


def test_every_scripted_answer_ends_in_a_fallback_or_a_stated_failure_and_every_row_is_kept(server, tmp_path):
    specs = [
        EpisodeSpec(
            "block-placement",
            "static",
            "dualmanip",
            seed,
            latency=LATENCY,
            config=RunConfig(backends=backends(server, model), env=ENV),
        )
        for seed, model in enumerate(SCRIPT)
    ]
    store = ResultStore(tmp_path / "results.sqlite", {"test": True})
    for row in run_local(specs):
        assert store.add(row)
    store.close()
    _, rows = read_store(tmp_path / "results.sqlite")
    by_model = {r.config["backends"]["vlm_model"]: r for r in rows}  # type: ignore[index]
    assert sorted(by_model) == sorted(SCRIPT)
    for model, row in by_model.items():
        assert not row.crashed, f"{model}: {row.reason}"
        text_ = f"{row.method_status} {' '.join(row.notes)}"
        if model in EXPECTED:
            assert not row.success and "planner failed" in row.method_status, (model, row.method_status)
            assert EXPECTED[model] in text_, (model, text_)
        else:
            assert "planner failed" not in row.method_status, row.method_status
            assert any("plan from vlm:good" in n for n in row.notes), row.notes


def test_a_real_plan_is_charged_its_measured_time_and_only_approved_grasps_are_pursued(server, monkeypatch):
    stepped: list[np.ndarray] = []
    step = PickPrimitive.step

    def recording_step(self, *args, **kwargs):
        stepped.append(np.array(self.T_world_grasp))
        return step(self, *args, **kwargs)

    monkeypatch.setattr(PickPrimitive, "step", recording_step)
    method = get_method("dualmanip")
    env = TaskEnv("block-placement", "static", EnvConfig(rates=Rates(camera_hz=4.0), max_episode_s=6.0))
    run_episode(env, method, 0, latency=LATENCY, backends=backends(server, "good"), settle_s=0.2)
    times = [float(n.split("after ")[1].split(" s")[0]) for _, n in method.events if "semantic result after" in n]
    assert times, method.events
    assert times[0] >= DELAY_S  # the server's answer time (and the job's own) is charged, not the declared 0.5 s
    approved = [r.T_world_grasp for r in method.gate.log if r.approved]
    for T in stepped:
        assert any(np.allclose(T, A, atol=1e-6) or np.allclose(T, symmetric_twin(A), atol=1e-6) for A in approved)


def test_the_cli_names_a_missing_endpoint_in_one_line():
    with pytest.raises(Exception, match="no VLM endpoint answers at http://127.0.0.1:9"):
        Backends(planner="vlm", vlm_url="http://127.0.0.1:9/v1", vlm_model="m").preflight()
