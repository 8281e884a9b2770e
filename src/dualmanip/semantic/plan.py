"""Plan types: the one format every planner returns, validated against the scene's object catalogue.

A plan is the paper's stage sequence S = {S_i}, S_i = {a_i, O_i^a, O_i^p} (OmniManip's format): each stage
has an action a_i, one active object O_i^a and the passive objects O_i^p it acts relative to. Each object
reference also names the *interaction region* on that object (the paper's functional region, whose
description prompts the segmenter) — a catalogue region name for the simulator's oracle segmentation, and
a free-text description for an open-vocabulary segmenter.

Why these four actions. The robot has one gripper, so a manipulation is "take the active object by some
region, then bring it somewhere relative to passive objects". Each of those is one stage because each is
one end-effector target T_i^* for the pose solver, and routing can redo a stage on its own (a lost grasp
re-runs the grasp stage only):

================  ========  =========================================================================
action            passives  meaning (and what the constraint generator makes of it)
================  ========  =========================================================================
grasp             0         take the active object at ``active.region`` (grasp contacts in its mask)
place             1         release it in/on ``passive[0]`` at its region (point distances)
insert            1         push it into a slot of ``passive[0]`` (distance + axis collinearity, tight)
position_between  2         set it down between ``passive[0]`` and ``passive[1]`` (midpoint)
================  ========  =========================================================================

A combined ``pick_place`` action would hide the grasp region and give one stage two targets, so it is two
stages here. A plan may end on a grasp ("pick up the snake").

Validation rules beyond the schema (checked by :func:`validate_plan` with the catalogue):

* object names must be catalogue names or aliases (case-insensitive) and come back as canonical names;
  region names must be regions of *that* object;
* the active object of every stage must be manipulable; one object is held at a time: every non-grasp
  stage moves the object grasped by the stage before it, and a grasp needs an empty gripper;
* a grasp stage without a region gets the object's **first** region — catalogues list the grasp region
  first (e.g. the snake's "middle");
* an empty ``description`` is filled from the catalogue (the region's description, else the object's).

Model output is only ever parsed with :func:`json.loads`; it is never evaluated.
"""

from __future__ import annotations

import copy
import difflib
import json
import re
from typing import Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, model_validator

from dualmanip.errors import InvalidInputError, PlanValidationError
from dualmanip.scene import Catalogue, ObjectEntry

Action = Literal["grasp", "place", "insert", "position_between"]
ACTIONS: tuple[Action, ...] = get_args(Action)
PASSIVE_COUNT: dict[Action, int] = {"grasp": 0, "place": 1, "insert": 1, "position_between": 2}
MAX_REPLY_CHARS = 200_000  # a plan is a few hundred characters; anything huge is not one

_CONFIG = ConfigDict(frozen=True, extra="forbid", str_strip_whitespace=True)


def _catalogue(info: ValidationInfo) -> Catalogue | None:
    return info.context.get("catalogue") if isinstance(info.context, dict) else None


def _key(name: str) -> str:
    return " ".join(name.lower().split())


def find_object(catalogue: Catalogue, name: str) -> ObjectEntry:
    """The entry whose name or alias equals ``name`` (case and spacing ignored); else a clear ValueError."""
    key = _key(name)
    for o in catalogue.objects:
        if key == _key(o.name) or key in (_key(a) for a in o.aliases):
            return o
    every = [o.name for o in catalogue.objects] + [a for o in catalogue.objects for a in o.aliases]
    close = difflib.get_close_matches(key, every, n=2, cutoff=0.6)
    hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
    raise ValueError(f"unknown object {name!r}{hint}; objects in the scene: {', '.join(catalogue.names)}")


def _find_region(entry: ObjectEntry, name: str) -> str:
    key = _key(name)
    for r in entry.regions:
        if key == _key(r.name):
            return r.name
    known = ", ".join(r.name for r in entry.regions) or "none (use null)"
    raise ValueError(f"{entry.name!r} has no region {name!r}; its regions: {known}")


class ObjectRef(BaseModel):
    """One object of a stage and the region of it the interaction happens at."""

    model_config = _CONFIG
    name: str = Field(min_length=1, max_length=200, description="catalogue name (or alias) of the object")
    region: str | None = Field(
        default=None, max_length=200, description="catalogue region of this object, or null for the whole object"
    )
    description: str = Field(
        default="",
        max_length=500,
        description="short description of the interaction region, e.g. 'the middle of the snake'",
    )

    @model_validator(mode="before")
    @classmethod
    def _ground(cls, data: Any, info: ValidationInfo) -> Any:
        cat = _catalogue(info)
        if cat is None or not isinstance(data, dict) or not isinstance(data.get("name"), str):
            return data
        entry = find_object(cat, data["name"])
        out = {**data, "name": entry.name}
        region = data.get("region")
        if isinstance(region, str):
            region = out["region"] = _find_region(entry, region)
        if not str(out.get("description") or "").strip():
            r = next((r for r in entry.regions if r.name == region), None)
            out["description"] = r.description if r else (entry.description or entry.name)
        return out


class Stage(BaseModel):
    """S_i = {a_i, O_i^a, O_i^p}: an action, the active object and the passive objects (see module doc)."""

    model_config = _CONFIG
    action: Action
    active: ObjectRef
    passive: tuple[ObjectRef, ...] = Field(default=(), max_length=2)

    @model_validator(mode="before")
    @classmethod
    def _default_grasp_region(cls, data: Any, info: ValidationInfo) -> Any:
        cat = _catalogue(info)
        if cat is None or not isinstance(data, dict) or data.get("action") != "grasp":
            return data
        active = data.get("active")
        if isinstance(active, dict) and isinstance(active.get("name"), str) and active.get("region") is None:
            try:
                entry = find_object(cat, active["name"])
            except ValueError:
                return data  # ObjectRef reports the unknown name
            if entry.regions:
                return {**data, "active": {**active, "region": entry.regions[0].name}}
        return data

    @model_validator(mode="after")
    def _check(self, info: ValidationInfo) -> Stage:
        want = PASSIVE_COUNT[self.action]
        if len(self.passive) != want:
            raise ValueError(f"action {self.action!r} takes {want} passive object(s), got {len(self.passive)}")
        names = [p.name for p in self.passive]
        if self.active.name in names:
            raise ValueError(f"{self.active.name!r} cannot be both the active and a passive object")
        if len(set(names)) != len(names):
            raise ValueError(f"the passive objects must differ, got {names}")
        cat = _catalogue(info)
        if cat is not None:
            entry = find_object(cat, self.active.name)
            if not entry.manipulable:
                movable = ", ".join(o.name for o in cat.objects if o.manipulable) or "none"
                raise ValueError(f"{entry.name!r} is a {entry.kind} the robot does not move; active objects: {movable}")
        return self

    @property
    def passive_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.passive)

    def describe(self) -> str:
        """The stage intent in words, e.g. ``insert the ram module into the pc chassis (RAM slot)``."""

        def ref(r: ObjectRef) -> str:
            return f"the {r.name}" + (f" ({r.region})" if r.region else "")

        if self.action == "grasp":
            return f"grasp {ref(self.active)}"
        if self.action == "position_between":
            return f"position {ref(self.active)} between {ref(self.passive[0])} and {ref(self.passive[1])}"
        prep = "into" if self.action == "insert" else "in/on"
        return f"{self.action} {ref(self.active)} {prep} {ref(self.passive[0])}"


class Plan(BaseModel):
    """A validated stage sequence and where it came from.

    ``latency_s`` is the measured wall-clock time the planner took; ``declared_latency_s``, when set, is
    the latency the benchmark charges instead (e.g. the paper's measured GPT call time).
    """

    model_config = _CONFIG
    instruction: str = Field(max_length=2000)
    stages: tuple[Stage, ...] = Field(max_length=8, json_schema_extra={"minItems": 1})
    planner: str
    latency_s: float = Field(ge=0.0, allow_inf_nan=False)
    declared_latency_s: float | None = Field(default=None, ge=0.0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _one_object_in_hand(self) -> Plan:
        if not self.stages:
            raise ValueError("a plan needs at least one stage")
        held: str | None = None
        for i, s in enumerate(self.stages, 1):
            if s.action == "grasp":
                if held is not None:
                    raise ValueError(f"stage {i} grasps {s.active.name!r} while {held!r} is still held")
                held = s.active.name
            elif held != s.active.name:
                have = f"holds {held!r}" if held else "holds nothing"
                raise ValueError(
                    f"stage {i} ({s.action}) moves {s.active.name!r} but the gripper {have}; "
                    f"add a 'grasp' stage of {s.active.name!r} before it"
                )
            else:
                held = None
        return self

    @property
    def charged_latency_s(self) -> float:
        """The latency the robot waits for this plan: the declared one if set, else the measured one."""
        return self.declared_latency_s if self.declared_latency_s is not None else self.latency_s


class PlanProposal(BaseModel):
    """What a model is asked to return: only the stages (the caller adds instruction, planner, latency)."""

    model_config = _CONFIG
    stages: tuple[Stage, ...] = Field(max_length=8, json_schema_extra={"minItems": 1})


def extract_json_object(text: str | bytes) -> dict[str, Any]:
    """The JSON object in a model reply, tolerating ``<think>`` blocks, code fences and prose around it.

    Parsing only (:func:`json.loads`, NaN/Infinity refused); raises :class:`InvalidInputError` with the reason.
    """
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    if len(text) > MAX_REPLY_CHARS:
        raise InvalidInputError(f"reply is {len(text)} characters, more than {MAX_REPLY_CHARS}; not a plan")
    body = re.sub(r"<think>.*?(</think>|$)", "", text, flags=re.DOTALL).strip()
    fence = re.search(r"```(?:json)?\s*(.*?)```", body, flags=re.DOTALL)
    if fence:
        body = fence.group(1).strip()
    if not body:
        raise InvalidInputError("reply is empty; expected a JSON object")

    def no_constants(c: str) -> None:
        raise InvalidInputError(f"reply uses {c}, which is not valid JSON")

    try:
        obj = json.loads(body, parse_constant=no_constants)
    except json.JSONDecodeError as first:
        start, end = body.find("{"), body.rfind("}")
        if start < 0 or end <= start:
            raise InvalidInputError(f"reply is not JSON ({first.msg} at char {first.pos})") from None
        try:
            obj = json.loads(body[start : end + 1], parse_constant=no_constants)
        except json.JSONDecodeError as e:
            raise InvalidInputError(f"reply is not JSON ({e.msg} at char {start + e.pos})") from None
    except RecursionError:
        raise InvalidInputError("reply nests too deeply to be a plan") from None
    if not isinstance(obj, dict):
        raise InvalidInputError(f"reply is a JSON {type(obj).__name__}, expected an object with a 'stages' list")
    return obj


def _one_line(err: ValidationError, limit: int = 4) -> str:
    parts = []
    for e in err.errors()[:limit]:
        loc = ".".join(str(x) for x in e["loc"]) or "plan"
        parts.append(f"{loc}: {e['msg'].removeprefix('Value error, ')}")
    more = f" (+{err.error_count() - limit} more)" if err.error_count() > limit else ""
    return "; ".join(parts) + more


def validate_plan(
    data: dict[str, Any] | str | bytes,
    catalogue: Catalogue,
    *,
    instruction: str | None = None,
    planner: str | None = None,
    latency_s: float | None = None,
    declared_latency_s: float | None = None,
) -> Plan:
    """A :class:`Plan` from a dict or JSON text, checked against the schema and ``catalogue``.

    ``data`` may be a whole plan or just ``{"stages": [...]}``; keyword arguments that are given replace
    the corresponding top-level fields. Names come back canonical (aliases resolved, regions filled as
    described in the module docstring). Raises :class:`PlanValidationError` naming what was wrong.
    """
    try:
        obj = extract_json_object(data) if isinstance(data, str | bytes) else data
    except InvalidInputError as e:
        raise PlanValidationError(str(e)) from None
    if not isinstance(obj, dict):
        raise PlanValidationError(f"a plan is a JSON object with a 'stages' list, got {type(obj).__name__}")
    obj = dict(obj)
    given = {"instruction": instruction, "planner": planner, "latency_s": latency_s}
    for key, value in given.items():
        if value is not None:
            obj[key] = value
    if declared_latency_s is not None:
        obj["declared_latency_s"] = declared_latency_s
    obj.setdefault("instruction", "")
    obj.setdefault("planner", "unknown")
    obj.setdefault("latency_s", 0.0)
    try:
        return Plan.model_validate(obj, context={"catalogue": catalogue})
    except ValidationError as e:
        raise PlanValidationError(f"invalid plan: {_one_line(e)}") from None
    except RecursionError:
        raise PlanValidationError("invalid plan: nested too deeply") from None


def plan_json_schema(catalogue: Catalogue | None = None) -> dict[str, Any]:
    """JSON schema of a :class:`PlanProposal`, in the strict subset OpenAI structured outputs accept.

    Every object lists all its properties as required and forbids others; references are inlined; with a
    ``catalogue`` the object and region names are enums, so constrained decoding (vLLM, OpenAI) can only
    produce names the scene has. Validation still runs on the reply.
    """
    raw = PlanProposal.model_json_schema()
    defs = raw.pop("$defs", {})

    def strict(node: Any) -> Any:
        if isinstance(node, list):
            return [strict(n) for n in node]
        if not isinstance(node, dict):
            return node
        if "$ref" in node:
            return strict(copy.deepcopy(defs[node["$ref"].split("/")[-1]]))
        out = {k: strict(v) for k, v in node.items() if k not in ("title", "default", "minLength", "maxLength")}
        if out.get("type") == "object" and "properties" in out:
            out["required"] = list(out["properties"])
            out["additionalProperties"] = False
        return out

    schema: dict[str, Any] = strict(raw)
    if catalogue is not None:
        ref = schema["properties"]["stages"]["items"]["properties"]["active"]["properties"]
        ref["name"]["enum"] = list(catalogue.names)
        regions = sorted({r.name for o in catalogue.objects for r in o.regions})
        ref["region"] = {"anyOf": [{"type": "string", "enum": regions}, {"type": "null"}], **_desc(ref["region"])}
        stage = schema["properties"]["stages"]["items"]["properties"]
        stage["passive"]["items"] = copy.deepcopy(stage["active"])
    return schema


def _desc(node: dict[str, Any]) -> dict[str, Any]:
    return {"description": node["description"]} if "description" in node else {}
