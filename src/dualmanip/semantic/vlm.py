"""An OpenAI-compatible chat client and the VLM planner built on it.

The client speaks the chat-completions wire format (``POST {base_url}/chat/completions``), so one code path
serves OpenAI (``https://api.openai.com/v1``), a local vLLM (``vllm serve <model>`` →
``http://127.0.0.1:8000/v1``) and Ollama (``http://127.0.0.1:11434/v1``). Images go as PNG data URIs;
replies are requested as JSON matching a schema (``response_format`` ``json_schema``, falling back to
``json_object`` and then to the prompt alone when a server rejects it with HTTP 400/422).

Failure contract: a timeout raises :class:`VLMTimeoutError` at once (the latency budget is already spent);
401/403 raise :class:`VLMAuthError`; a refused connection raises :class:`VLMError` naming the URL; 429 and
5xx are retried ``max_retries`` times, then :class:`VLMError`. A reply that is not JSON, or that the
caller's parser rejects, is sent back to the model with the reason, up to ``max_retries`` times, then
:class:`VLMOutputError`. Replies are only ever parsed as JSON, never executed.

The API key is read from the environment variable ``api_key_env`` at each request; it is never stored,
logged or put into an error message (servers that echo it have it redacted).
"""

from __future__ import annotations

import base64
import io
import json
import logging
import os
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from http.client import HTTPException
from typing import Any, Literal, TypeVar

import numpy as np

from dualmanip.errors import (
    ConfigError,
    DualManipError,
    InvalidInputError,
    PlanningError,
    VLMAuthError,
    VLMError,
    VLMOutputError,
    VLMTimeoutError,
)
from dualmanip.scene import Catalogue
from dualmanip.semantic.plan import Plan, extract_json_object, plan_json_schema, validate_plan

_log = logging.getLogger(__name__)
T = TypeVar("T")

# Measured model-call latencies from the paper (Table III, CLEA's adaptation latency: state verification +
# semantic replanning). The benchmark charges these for a simulated model call when no endpoint is measured.
GPT_CALL_LATENCY_S = 6.376  # GPT-5.6 Terra through the OpenAI API
QWEN_CALL_LATENCY_S = 4.329  # Qwen3.5-2B deployed locally
DECLARED_LATENCY_S = {"gpt": GPT_CALL_LATENCY_S, "qwen": QWEN_CALL_LATENCY_S}

ResponseFormat = Literal["json_schema", "json_object", "none"]
_FALLBACK: dict[ResponseFormat, ResponseFormat] = {"json_schema": "json_object", "json_object": "none"}
_LOOPBACK = {"localhost", "127.0.0.1", "::1"}


@dataclass(frozen=True)
class VLMConfig:
    """Where and how to call the model.

    ``timeout_s`` bounds each wait on the socket (connect, and each read); ``max_retries`` is the number
    of extra attempts for server errors and, separately, for unusable replies. ``declared_latency_s``, if
    set, is recorded in each plan as the latency the benchmark charges (see :data:`DECLARED_LATENCY_S`);
    otherwise the measured wall-clock time is charged.
    """

    base_url: str
    model: str
    api_key_env: str = "OPENAI_API_KEY"
    timeout_s: float = 60.0
    max_retries: int = 2
    declared_latency_s: float | None = None
    temperature: float = 0.0
    max_tokens: int = 1024
    response_format: ResponseFormat = "json_schema"
    retry_backoff_s: float = 0.5

    def __post_init__(self) -> None:
        scheme = urllib.parse.urlsplit(self.base_url).scheme
        if scheme not in ("http", "https"):
            raise ConfigError(f"VLM base_url {self.base_url!r} must start with http:// or https://")
        if not self.model.strip():
            raise ConfigError("VLM model name is empty; set it to the name your server serves")
        if not self.timeout_s > 0 or self.max_retries < 0 or self.retry_backoff_s < 0:
            raise ConfigError("VLM timeout_s must be > 0 and max_retries, retry_backoff_s >= 0")

    @property
    def url(self) -> str:
        return self.base_url.rstrip("/") + "/chat/completions"

    @classmethod
    def openai(cls, model: str, **kwargs: Any) -> VLMConfig:
        """The OpenAI API (key in ``OPENAI_API_KEY``)."""
        return cls("https://api.openai.com/v1", model, **kwargs)

    @classmethod
    def local(cls, model: str, port: int = 8000, **kwargs: Any) -> VLMConfig:
        """A local server: vLLM listens on 8000 by default, Ollama on 11434."""
        return cls(f"http://127.0.0.1:{port}/v1", model, **kwargs)


def image_data_uri(image: np.ndarray) -> str:
    """A ``data:image/png;base64,…`` URI of an (H, W, 3|4) or (H, W) image, uint8 or float in [0, 1]."""
    from PIL import Image

    arr = np.asarray(image)
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)) or 0 in arr.shape:
        raise InvalidInputError(f"image has shape {arr.shape}; expected (H, W, 3), (H, W, 4) or (H, W)")
    if arr.dtype != np.uint8:
        if not np.issubdtype(arr.dtype, np.floating) or not np.all(np.isfinite(arr)):
            raise InvalidInputError(f"image dtype {arr.dtype} is not uint8 or finite float in [0, 1]")
        arr = (np.clip(arr, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _one_line(text: str, secret: str | None, limit: int = 200) -> str:
    if secret:
        text = text.replace(secret, "***")
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _server_message(body: bytes) -> str:
    text = body.decode("utf-8", errors="replace")
    try:
        err = json.loads(text).get("error", text)
        return str(err.get("message", err) if isinstance(err, dict) else err)
    except (ValueError, AttributeError):
        return text


class VLMClient:
    """Chat completions over HTTP (standard library only). Reusable by any module that asks a model for JSON."""

    def __init__(self, config: VLMConfig) -> None:
        self.config = config
        self.response_format: ResponseFormat = config.response_format  # lowered when a server rejects it
        host = urllib.parse.urlsplit(config.base_url).hostname or ""
        # Loopback servers are reached directly even when a proxy is configured for the outside world.
        handlers = [urllib.request.ProxyHandler({})] if host in _LOOPBACK else []
        self._opener = urllib.request.build_opener(*handlers)

    def __repr__(self) -> str:
        return f"VLMClient({self.config.model!r} at {self.config.url})"

    def _key(self) -> str | None:
        return os.environ.get(self.config.api_key_env) or None

    def ping(self, *, timeout_s: float = 5.0) -> None:
        """Raise :class:`ConfigError` when nothing answers at the endpoint (``GET /models``). Any HTTP
        answer, even an error, shows a server is there; only a refused or unanswered connection fails."""
        url = self.config.base_url.rstrip("/") + "/models"
        request = urllib.request.Request(url, headers={"Accept": "application/json"}, method="GET")
        try:
            with self._opener.open(request, timeout=timeout_s) as resp:
                resp.read()
        except urllib.error.HTTPError:
            return
        except (urllib.error.URLError, TimeoutError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            raise ConfigError(
                f"no VLM endpoint answers at {self.config.base_url} ({reason}); start an OpenAI-compatible server "
                "(vLLM: `vllm serve MODEL`; Ollama: `ollama serve`) or set --vlm-url, --vlm-model and --vlm-api-key-env"
            ) from None

    def chat(
        self, messages: Sequence[dict[str, Any]], *, schema: dict[str, Any] | None = None, name: str = "reply"
    ) -> str:
        """The assistant's text for ``messages``; with ``schema``, JSON output is requested (see module doc)."""
        cfg = self.config
        server_errors = 0
        while True:
            payload: dict[str, Any] = {
                "model": cfg.model,
                "messages": list(messages),
                "temperature": cfg.temperature,
                "max_tokens": cfg.max_tokens,
            }
            if schema is not None and self.response_format == "json_schema":
                payload["response_format"] = {
                    "type": "json_schema",
                    "json_schema": {"name": name, "schema": schema, "strict": True},
                }
            elif schema is not None and self.response_format == "json_object":
                payload["response_format"] = {"type": "json_object"}
            status, body = self._post(payload)
            if status == 200:
                return self._content(body)
            msg = _one_line(_server_message(body), self._key())
            if status in (401, 403):
                raise VLMAuthError(self._auth_message(status, msg))
            if status in (400, 422) and schema is not None and self.response_format in _FALLBACK:
                lower = _FALLBACK[self.response_format]
                _log.info(
                    "%s rejected response_format %s (%s); retrying with %s", cfg.url, self.response_format, msg, lower
                )
                self.response_format = lower
                continue
            if status == 429 or status >= 500:
                server_errors += 1
                if server_errors <= cfg.max_retries:
                    time.sleep(cfg.retry_backoff_s * server_errors)
                    continue
                raise VLMError(f"{cfg.url} answered HTTP {status} ({msg}) {server_errors} times; check the server")
            raise VLMError(f"{cfg.url} answered HTTP {status} ({msg}); check base_url and model {cfg.model!r}")

    def _auth_message(self, status: int, msg: str) -> str:
        env = self.config.api_key_env
        if self._key() is None:
            return f"{self.config.url} refused the request (HTTP {status}) and {env} is not set; set {env} to your key"
        return f"{self.config.url} refused the key in {env} (HTTP {status}: {msg}); set {env} to a valid key"

    def _post(self, payload: dict[str, Any]) -> tuple[int, bytes]:
        cfg = self.config
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if (key := self._key()) is not None:
            headers["Authorization"] = f"Bearer {key}"
        data = json.dumps(payload).encode("utf-8")
        request = urllib.request.Request(cfg.url, data=data, headers=headers, method="POST")
        t0 = time.perf_counter()
        try:
            with self._opener.open(request, timeout=cfg.timeout_s) as resp:
                status, body = resp.status, resp.read()
        except urllib.error.HTTPError as e:
            status, body = e.code, e.read() if e.fp is not None else b""
        except TimeoutError:
            raise self._timeout() from None
        except urllib.error.URLError as e:
            if isinstance(e.reason, TimeoutError):
                raise self._timeout() from None
            raise VLMError(f"could not reach {cfg.url} ({e.reason}); start the model server or fix base_url") from None
        except (HTTPException, OSError) as e:  # dropped connection mid-reply: worth a retry
            status, body = 503, f"connection lost: {e}".encode()
        _log.debug("POST %s model=%s -> HTTP %s in %.3f s", cfg.url, cfg.model, status, time.perf_counter() - t0)
        return status, body

    def _timeout(self) -> VLMTimeoutError:
        cfg = self.config
        return VLMTimeoutError(
            f"{cfg.model} at {cfg.url} did not answer within {cfg.timeout_s:g} s; raise timeout_s or use a faster model"
        )

    def _content(self, body: bytes) -> str:
        try:
            message = json.loads(body)["choices"][0]["message"]
        except (ValueError, KeyError, IndexError, TypeError):
            return body.decode("utf-8", errors="replace")[:2000]  # treated as a malformed reply upstream
        if isinstance(message, dict) and message.get("refusal"):
            raise VLMError(f"{self.config.model} refused: {_one_line(str(message['refusal']), self._key())}")
        content = message.get("content") if isinstance(message, dict) else None
        if isinstance(content, list):  # some servers return content parts
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        return content if isinstance(content, str) else ""

    def chat_validated(
        self,
        messages: Sequence[dict[str, Any]],
        schema: dict[str, Any],
        parse: Callable[[dict[str, Any]], T],
        *,
        name: str = "reply",
    ) -> T:
        """``parse`` of the JSON object the model returns; rejected replies are sent back with the reason.

        ``parse`` rejects a reply by raising a :class:`DualManipError` (not a VLMError) or ``ValueError``.
        """
        convo = list(messages)
        reason = ""
        for attempt in range(self.config.max_retries + 1):
            content = self.chat(convo, schema=schema, name=name)
            try:
                return parse(extract_json_object(content))
            except VLMError:
                raise
            except (DualManipError, ValueError) as e:
                reason = str(e)
                _log.info("reply %d from %s rejected: %s", attempt + 1, self.config.model, reason)
                convo += [
                    {"role": "assistant", "content": content[:4000]},
                    {
                        "role": "user",
                        "content": f"Your reply was rejected: {reason}. Reply again with only the corrected JSON "
                        "object that matches the schema.",
                    },
                ]
        n = self.config.max_retries + 1
        raise VLMOutputError(f"{self.config.model} gave no valid reply in {n} attempt(s); last problem: {reason}")

    def chat_json(
        self, messages: Sequence[dict[str, Any]], schema: dict[str, Any], *, name: str = "reply"
    ) -> dict[str, Any]:
        """The JSON object the model returns for ``messages`` (retried while the reply is not JSON)."""
        return self.chat_validated(messages, schema, lambda d: d, name=name)


_EXAMPLE = {
    "stages": [
        {
            "action": "grasp",
            "active": {"name": "cup", "region": "handle", "description": "the cup's handle"},
            "passive": [],
        },
        {
            "action": "place",
            "active": {"name": "cup", "region": None, "description": "the bottom of the cup"},
            "passive": [{"name": "saucer", "region": None, "description": "the centre of the saucer"}],
        },
    ]
}


def plan_system_prompt(catalogue: Catalogue, schema: dict[str, Any]) -> str:
    """The planner's instructions: the stage format, the actions, the scene's catalogue and the schema."""
    lines = [
        "You are the task parser of a robot arm with one parallel gripper. Split the user's instruction into stages.",
        'A stage is {"action", "active", "passive"}: "active" is the object the gripper takes or holds, "passive" '
        'the objects it is moved relative to. Each object is {"name", "region", "description"}: "region" is one '
        'of that object\'s regions listed below (or null for the whole object) and "description" says in a few '
        "words where the interaction happens on it.",
        "Actions: grasp = take the active object by a region (passive: []); place = put the held object in or on "
        "one passive object; insert = push the held object into a slot of one passive object; position_between = "
        "set the held object down between exactly two passive objects.",
        "Rules: begin with a grasp of the object to move; every other stage moves the object grasped just before "
        "it; use only the object and region names listed; reply with the JSON object only, no prose.",
        "Objects in the scene:",
    ]
    for o in catalogue.objects:
        also = f"; also called {', '.join(o.aliases)}" if o.aliases else ""
        movable = "movable" if o.manipulable else "not movable"
        regions = "; ".join(f'"{r.name}": {r.description}' for r in o.regions) or "none"
        grasp = " (the first is its usual grasp region)" if o.manipulable and o.regions else ""
        lines.append(f'- "{o.name}" ({o.kind}, {movable}{also}): {o.description or o.name}. Regions{grasp}: {regions}')
    lines += [
        "JSON schema of the reply: " + json.dumps(schema, separators=(",", ":")),
        'Example for a different scene (a cup and a saucer), "put the cup on the saucer": ' + json.dumps(_EXAMPLE),
    ]
    return "\n".join(lines)


class VLMPlanner:
    """:class:`~dualmanip.semantic.planner.Planner` that asks a vision-language model for the stages."""

    def __init__(self, config: VLMConfig, *, client: VLMClient | None = None) -> None:
        self.config = config
        self.client = client or VLMClient(config)

    @property
    def name(self) -> str:
        return f"vlm:{self.config.model}"

    def plan(self, instruction: str, catalogue: Catalogue, images: Sequence[np.ndarray] = ()) -> Plan:
        if not instruction.strip():
            raise PlanningError("the instruction is empty; say what to move and where")
        if len(instruction) > 2000:
            raise PlanningError(f"the instruction is {len(instruction)} characters; keep it to one sentence")
        t0 = time.perf_counter()
        schema = plan_json_schema(catalogue)
        text = f"Instruction: {instruction}"
        user: str | list[dict[str, Any]] = text
        if images:
            text += f"\nThe {len(images)} image(s) show the scene from the robot's cameras."
            user = [{"type": "text", "text": text}]
            user += [{"type": "image_url", "image_url": {"url": image_data_uri(im)}} for im in images]
        messages: list[dict[str, Any]] = [
            {"role": "system", "content": plan_system_prompt(catalogue, schema)},
            {"role": "user", "content": user},
        ]

        def parse(data: dict[str, Any]) -> Plan:
            return validate_plan(
                data,
                catalogue,
                instruction=instruction,
                planner=self.name,
                latency_s=0.0,
                declared_latency_s=self.config.declared_latency_s,
            )

        plan = self.client.chat_validated(messages, schema, parse, name="dualmanip_plan")
        return plan.model_copy(update={"latency_s": time.perf_counter() - t0})
