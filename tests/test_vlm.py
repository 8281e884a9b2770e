"""The OpenAI-compatible client and VLM planner against a real HTTP server on 127.0.0.1 run by the test.

The server speaks just enough of ``POST /v1/chat/completions`` and plays a script of replies: good JSON,
malformed JSON, slow answers, HTTP errors. It records every request so the tests can check what was sent.
"""

import base64
import io
import logging
import socket
import time

import numpy as np
import pytest
from PIL import Image

from dualmanip.errors import ConfigError, PlanningError, VLMAuthError, VLMError, VLMOutputError, VLMTimeoutError
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.semantic.planner import get_planner
from dualmanip.semantic.vlm import (
    GPT_CALL_LATENCY_S,
    QWEN_CALL_LATENCY_S,
    VLMClient,
    VLMConfig,
    VLMPlanner,
    image_data_uri,
)
from fake_openai import FakeOpenAI, completion, error, good, serve, slow, text  # noqa: F401

SNAKE = Catalogue(
    (
        ObjectEntry(
            name="soft snake",
            aliases=("snake", "toy snake"),
            bodies=("snake",),
            root_body="snake",
            kind="deformable",
            manipulable=True,
            regions=(Region("middle", "the middle of the snake", ("snake",)), Region("head", "its head", ("snake",))),
        ),
        ObjectEntry(
            name="bowl",
            aliases=("dish",),
            bodies=("bowl",),
            root_body="bowl",
            kind="fixture",
            manipulable=False,
            regions=(Region("inside", "inside", ("bowl",)),),
        ),
    )
)
PLAN = {
    "stages": [
        {"action": "grasp", "active": {"name": "snake", "region": "middle", "description": ""}, "passive": []},
        {
            "action": "place",
            "active": {"name": "snake", "region": None, "description": ""},
            "passive": [{"name": "bowl", "region": "inside", "description": "the inside of the bowl"}],
        },
    ]
}
KEY = "sk-test-very-secret-0123456789"


@pytest.fixture
def server():
    with serve() as srv:
        yield srv


@pytest.fixture
def key(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    return KEY


def config(srv, **kw):
    return VLMConfig(srv.base_url, "test-model", **{"timeout_s": 5.0, "max_retries": 2, "retry_backoff_s": 0.0, **kw})


def test_good_reply_becomes_a_validated_plan_with_measured_latency(server, key):
    server.script = [good(PLAN)]
    plan = VLMPlanner(config(server)).plan("put the snake in the bowl", SNAKE)
    assert [s.describe() for s in plan.stages] == [
        "grasp the soft snake (middle)",
        "place the soft snake in/on the bowl (inside)",
    ]
    assert plan.planner == "vlm:test-model" and plan.instruction == "put the snake in the bowl"
    assert 0 < plan.latency_s < 5 and plan.charged_latency_s == plan.latency_s
    (req,) = server.requests
    body = req["body"]
    assert req["path"] == "/v1/chat/completions" and body["model"] == "test-model" and body["temperature"] == 0
    assert body["response_format"]["type"] == "json_schema"
    assert body["response_format"]["json_schema"]["strict"] is True
    system = body["messages"][0]["content"]
    assert '"soft snake"' in system and "toy snake" in system and '"middle"' in system and "position_between" in system
    assert body["messages"][1]["content"] == "Instruction: put the snake in the bowl"  # no images: plain text


def test_malformed_then_good_is_retried_with_the_reason(server, key):
    server.script = [text("Sure! Here is the plan: {stages: [grasp the snake]}"), good(PLAN)]
    plan = VLMPlanner(config(server)).plan("put the snake in the bowl", SNAKE)
    assert plan.stages[1].passive_names == ("bowl",)
    assert len(server.requests) == 2
    second = server.requests[1]["body"]["messages"]
    assert second[-2] == {"role": "assistant", "content": "Sure! Here is the plan: {stages: [grasp the snake]}"}
    assert second[-1]["role"] == "user" and "rejected: reply is not JSON" in second[-1]["content"]


def test_a_plan_failing_validation_is_sent_back_with_the_validation_error(server, key):
    wrong = {"stages": [{**PLAN["stages"][0], "active": {"name": "banana", "region": None, "description": ""}}]}
    server.script = [good(wrong), good(PLAN)]
    VLMPlanner(config(server)).plan("put the snake in the bowl", SNAKE)
    feedback = server.requests[1]["body"]["messages"][-1]["content"]
    assert "unknown object 'banana'" in feedback and "soft snake, bowl" in feedback


def test_a_model_that_never_gives_valid_json_is_an_error_after_the_retries(server, key):
    server.script = [text("no")]
    with pytest.raises(VLMOutputError, match=r"no valid reply in 3 attempt\(s\); last problem: reply is not JSON"):
        VLMPlanner(config(server)).plan("put the snake in the bowl", SNAKE)
    assert len(server.requests) == 3


def test_slow_server_raises_timeout_quickly(server, key):
    server.script = [slow(3.0, PLAN)]
    t0 = time.perf_counter()
    with pytest.raises(VLMTimeoutError, match="did not answer within 0.3 s"):
        VLMPlanner(config(server, timeout_s=0.3)).plan("put the snake in the bowl", SNAKE)
    assert time.perf_counter() - t0 < 1.5
    assert len(server.requests) == 1  # no retry: the latency budget is already spent


def test_401_is_a_clear_auth_error_that_never_shows_the_key(server, key, caplog):
    server.script = [error(401, f"Incorrect API key provided: {KEY}")]
    with caplog.at_level(logging.DEBUG), pytest.raises(VLMAuthError, match="set OPENAI_API_KEY to a valid key") as err:
        VLMPlanner(config(server)).plan("put the snake in the bowl", SNAKE)
    assert KEY not in str(err.value) and "***" in str(err.value)
    assert KEY not in caplog.text and "HTTP 401" in caplog.text
    assert server.requests[0]["headers"]["Authorization"] == f"Bearer {KEY}"


def test_missing_key_is_named_and_no_authorization_header_is_sent(server, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    server.script = [error(403, "forbidden")]
    with pytest.raises(VLMAuthError, match="OPENAI_API_KEY is not set; set OPENAI_API_KEY"):
        VLMPlanner(config(server)).plan("put the snake in the bowl", SNAKE)
    assert "Authorization" not in server.requests[0]["headers"]


def test_key_comes_from_the_configured_env_var_only(server, monkeypatch):
    monkeypatch.setenv("MY_QWEN_KEY", "local-key-42")
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    server.script = [good(PLAN)]
    cfg = config(server, api_key_env="MY_QWEN_KEY")
    client = VLMClient(cfg)
    VLMPlanner(cfg, client=client).plan("put the snake in the bowl", SNAKE)
    assert server.requests[0]["headers"]["Authorization"] == "Bearer local-key-42"
    assert "local-key-42" not in repr(client) + repr(cfg)


def test_json_schema_rejected_falls_back_to_json_object(server, key):
    server.script = [error(400, "response_format json_schema is not supported by this model"), good(PLAN)]
    planner = VLMPlanner(config(server))
    planner.plan("put the snake in the bowl", SNAKE)
    formats = [r["body"].get("response_format", {}).get("type") for r in server.requests]
    assert formats == ["json_schema", "json_object"]
    assert planner.client.response_format == "json_object"  # remembered for the next call
    planner.plan("put the snake in the bowl", SNAKE)
    assert server.requests[-1]["body"]["response_format"] == {"type": "json_object"}


def test_images_are_sent_as_png_data_uris(server, key, rng):
    server.script = [good(PLAN)]
    images = [rng.integers(0, 256, (24, 32, 3), dtype=np.uint8), rng.random((8, 6, 3))]
    VLMPlanner(config(server)).plan("put the snake in the bowl", SNAKE, images=images)
    parts = server.requests[0]["body"]["messages"][1]["content"]
    assert parts[0]["type"] == "text" and "Instruction: put the snake in the bowl" in parts[0]["text"]
    urls = [p["image_url"]["url"] for p in parts[1:]]
    assert len(urls) == 2 and all(u.startswith("data:image/png;base64,") for u in urls)
    decoded = [np.asarray(Image.open(io.BytesIO(base64.b64decode(u.split(",", 1)[1])))) for u in urls]
    assert np.array_equal(decoded[0], images[0]) and decoded[1].shape == (8, 6, 3)


def test_bad_image_is_refused_before_any_request(server, key):
    from dualmanip.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match="shape"):
        image_data_uri(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(InvalidInputError, match="finite"):
        image_data_uri(np.full((4, 4, 3), np.nan))


def test_server_errors_are_retried_then_reported(server, key):
    server.script = [error(500, "overloaded"), good(PLAN)]
    VLMPlanner(config(server)).plan("put the snake in the bowl", SNAKE)
    assert len(server.requests) == 2
    server.requests.clear()
    server.script = [error(503, "down")]
    with pytest.raises(VLMError, match=r"HTTP 503 \(down\) 3 times"):
        VLMPlanner(config(server)).plan("put the snake in the bowl", SNAKE)
    assert len(server.requests) == 3


def test_connection_refused_names_the_url(key):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = VLMConfig(f"http://127.0.0.1:{port}/v1", "m", timeout_s=2.0)
    with pytest.raises(VLMError, match=rf"could not reach http://127.0.0.1:{port}/v1/chat/completions"):
        VLMPlanner(cfg).plan("put the snake in the bowl", SNAKE)


def test_model_refusal_and_other_http_errors_are_clear(server, key):
    server.script = [lambda req: (200, {"choices": [{"message": {"content": None, "refusal": "I can't."}}]}, 0.0)]
    with pytest.raises(VLMError, match="test-model refused: I can't"):
        VLMPlanner(config(server)).plan("put the snake in the bowl", SNAKE)
    server.script = [error(404, "model 'test-model' not found")]
    with pytest.raises(VLMError, match="HTTP 404.*check base_url and model 'test-model'"):
        VLMClient(config(server, response_format="none")).chat([{"role": "user", "content": "hi"}])


def test_chat_json_is_reusable_for_other_questions(server, key):
    server.script = [text('```json\n{"relation": "collinear"}\n```')]
    reply = VLMClient(config(server)).chat_json([{"role": "user", "content": "pick"}], {"type": "object"}, name="c")
    assert reply == {"relation": "collinear"}
    assert server.requests[0]["body"]["response_format"]["json_schema"]["name"] == "c"


def test_declared_latency_and_registry(server, key):
    server.script = [good(PLAN)]
    planner = get_planner("vlm", base_url=server.base_url, model="qwen", declared_latency_s=QWEN_CALL_LATENCY_S)
    plan = planner.plan("put the snake in the bowl", SNAKE)
    assert plan.charged_latency_s == 4.329 and plan.latency_s < 4.329 and plan.planner == "vlm:qwen"
    assert GPT_CALL_LATENCY_S == 6.376


def test_config_and_instruction_are_checked():
    with pytest.raises(ConfigError, match="http"):
        VLMConfig("127.0.0.1:8000/v1", "m")
    with pytest.raises(ConfigError, match="timeout_s"):
        VLMConfig("http://127.0.0.1:8000/v1", "m", timeout_s=0)
    assert VLMConfig.local("qwen", port=11434).url == "http://127.0.0.1:11434/v1/chat/completions"
    with pytest.raises(PlanningError, match="empty"):
        VLMPlanner(VLMConfig.local("qwen")).plan("  ", SNAKE)
