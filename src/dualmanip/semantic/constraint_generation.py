"""Constraint generation per stage: which relations of :mod:`~dualmanip.semantic.constraints` tie which anchors.

Two generators behind one interface, ``generate(stage, anchors, image=None) -> ConstraintSet``:

* :class:`EmbeddedConstraintGenerator` — rules by action (no model):

  ===================  ======================================================================================
  place, container     ``above(active.bottom, passive0.point, 2–4 cm)``: released centred over the opening, just
                       above the rim; ``parallel(active.up, world.up)``: carried upright as it is held
  place, deformable    ``above(active.grasp, passive0.base, 60–100 % of the container's depth)``: the held part
                       lowered into it so the rest piles on the floor first; upright
  place, flat seat     ``above(active.bottom, passive0.support, 1–3 mm)``; upright; ``parallel(active.axis,
                       passive0.axis)`` with the seat's symmetry (4-fold for a square seat and object)
  insert               ``collinear(active.region_tip + active.up, the vertical through the slot)``;
                       ``point_plane(active.region_tip, 2 mm under the slot's rail tops)``;
                       ``parallel(active.region_axis, passive0.direction)`` — directed when both are keyed
                       (the connector sits off the object's centre and the slot's region extends further at
                       one end, like a PCIe slot's bracket window), else either way round
  position_between     ``above(active.bottom, between.mid, 0.5–1.5 cm)``; upright;
                       ``perpendicular(active.closing_axis, between.line)``: the fingers open away from both
  ===================  ======================================================================================

  A container is an opening region at least 3 cm deep; a shallower region is a seat.

* :class:`VLMConstraintGenerator` — asks a vision-language model (through
  :class:`~dualmanip.semantic.vlm.VLMClient`) with the scene image annotated with every anchor, the stage
  intent and the relation set, for a JSON list of relations over the anchor names. The reply is validated
  by pydantic against the relation set and the anchors of this stage — unknown relation or anchor names are
  rejected with the reason (and sent back to the model to correct); it is never evaluated as code.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator

from dualmanip.errors import PlanValidationError, UnknownNameError
from dualmanip.semantic.anchors import AnchorSet
from dualmanip.semantic.constraints import (
    RELATIONS,
    Above,
    Collinear,
    ConstraintSet,
    Inside,
    Parallel,
    Perpendicular,
    PointPlane,
    PointPoint,
    Relation,
)
from dualmanip.semantic.grounding import is_opening
from dualmanip.semantic.plan import Stage

CONTAINER_DEPTH_M = 0.03
RELEASE_ABOVE_RIM_M = (0.02, 0.04)
SEAT_GAP_M = (0.001, 0.003)
INSERT_DEPTH_M = 0.002
BETWEEN_GAP_M = (0.005, 0.015)
KEY_OFFSET_M = 0.01
SQUARE_RATIO = 0.9


@runtime_checkable
class ConstraintGenerator(Protocol):
    @property
    def name(self) -> str: ...

    def generate(self, stage: Stage, anchors: AnchorSet, image: np.ndarray | None = None) -> ConstraintSet: ...


def _square(half: np.ndarray) -> bool:
    return bool(min(half[0], half[1]) > SQUARE_RATIO * max(half[0], half[1]))


class EmbeddedConstraintGenerator:
    """Rule-based constraint generation (see the module doc)."""

    @property
    def name(self) -> str:
        return "embedded"

    def generate(self, stage: Stage, anchors: AnchorSet, image: np.ndarray | None = None) -> ConstraintSet:
        A = anchors
        up = A["world.up"]
        upright = Parallel(A["active.up"], up, fold=1, label="parallel(active.up, world.up)")
        rel: list[Relation]
        if stage.action == "grasp":
            rel = []
        elif stage.action == "place":
            g = A.passive[0]
            depth = g.top_z_m - g.base_z_m
            container = depth >= CONTAINER_DEPTH_M and (is_opening(g.description) or is_opening(g.region or ""))
            if A.active.deformable and container:
                lo, hi = 0.6 * depth, 1.0 * depth
                rel = [
                    Above(A["active.grasp"], A["passive0.base"], lo, hi, label="above(active.grasp, passive0.base)"),
                    upright,
                ]
            elif container:
                lo, hi = RELEASE_ABOVE_RIM_M
                rel = [
                    Above(A["active.bottom"], A["passive0.point"], lo, hi, label="above(active.bottom, passive0.point)")
                ]
                rel.append(upright)
            else:
                lo, hi = SEAT_GAP_M
                rel = [
                    Above(
                        A["active.bottom"],
                        A["passive0.support"],
                        lo,
                        hi,
                        label="above(active.bottom, passive0.support)",
                    ),
                    upright,
                ]
                active_half = _extent(A)
                fold: Literal[2, 4] = 4 if _square(g.half_extent_m) and _square(active_half) else 2
                rel.append(
                    Parallel(
                        A["active.axis"], A["passive0.axis"], fold=fold, label="parallel(active.axis, passive0.axis)"
                    )
                )
        elif stage.action == "insert":
            g = A.passive[0]
            tip = "active.region_tip" if A.has("active.region_tip") else "active.bottom"
            axis = "active.region_axis" if A.has("active.region_axis") else "active.axis"
            slot_top = np.array([*g.point_world_m[:2], g.support_z_m])
            keyed = (
                A.has("active.region")
                and abs(float(A["active.region"] @ A[axis])) > KEY_OFFSET_M
                and abs(g.skew_m) > 0.003
            )
            rel = [
                Collinear(A[tip], A["active.up"], slot_top, up, label=f"collinear({tip}+active.up, passive0 vertical)"),
                PointPlane(
                    A[tip],
                    slot_top,
                    up,
                    -INSERT_DEPTH_M,
                    -INSERT_DEPTH_M,
                    label=f"point_plane({tip}, passive0.support)",
                ),
                Parallel(
                    A[axis],
                    A["passive0.direction"],
                    fold=1 if keyed else 2,
                    label=f"parallel({axis}, passive0.direction)",
                ),
            ]
        elif stage.action == "position_between":
            lo, hi = BETWEEN_GAP_M
            rel = [
                Above(A["active.bottom"], A["between.mid"], lo, hi, label="above(active.bottom, between.mid)"),
                upright,
                Perpendicular(
                    A["active.closing_axis"],
                    A["between.line"],
                    label="perpendicular(active.closing_axis, between.line)",
                ),
            ]
        else:  # pragma: no cover - Stage validation admits only the four actions
            raise PlanValidationError(f"no constraint rules for action {stage.action!r}")
        return ConstraintSet(tuple(rel), self.name, stage.describe())


def _extent(A: AnchorSet) -> np.ndarray:
    """Robust half extents of the active object's cloud along its frame axes."""
    p = A.active.points_object_m
    lo, hi = np.percentile(p, [2, 98], axis=0)
    return (hi - lo) / 2


# -- the VLM's reply: relations over anchor names, validated, never executed ---------------------------------
RelationName = str
_NEEDS: dict[str, tuple[str, ...]] = {
    "point_point": ("active_point", "target_point"),
    "point_plane": ("active_point", "target_point", "target_axis", "min_m", "max_m"),
    "parallel": ("active_axis", "target_axis"),
    "perpendicular": ("active_axis", "target_axis"),
    "collinear": ("active_point", "active_axis", "target_point", "target_axis"),
    "above": ("active_point", "target_point", "min_m", "max_m"),
    "inside": ("active_point", "target_point", "radius_m", "min_m", "max_m"),
}
assert set(_NEEDS) == set(RELATIONS)
_ANCHOR_FIELDS = {
    "active_point": ("point", "object"),
    "active_axis": ("direction", "object"),
    "target_point": ("point", "world"),
    "target_axis": ("direction", "world"),
}
_LEN = Field(default=None, ge=-1.0, le=1.0, allow_inf_nan=False)


class RelationSpec(BaseModel):
    """One relation as the model names it: a relation kind and the anchors / numbers it needs."""

    model_config = ConfigDict(frozen=True, extra="forbid", str_strip_whitespace=True)
    relation: str = Field(max_length=200)
    active_point: str | None = Field(default=None, max_length=60)
    active_axis: str | None = Field(default=None, max_length=60)
    target_point: str | None = Field(default=None, max_length=60)
    target_axis: str | None = Field(default=None, max_length=60)
    distance_m: float | None = _LEN
    min_m: float | None = _LEN
    max_m: float | None = _LEN
    radius_m: float | None = Field(default=None, ge=0.0, le=1.0, allow_inf_nan=False)
    fold: Literal[1, 2, 4] | None = None
    weight: float | None = Field(default=None, gt=0.0, le=100.0, allow_inf_nan=False)

    @field_validator("relation")
    @classmethod
    def _known_relation(cls, v: str) -> str:
        if v not in RELATIONS:
            raise ValueError(f"unknown relation {v[:40]!r}; choose one of {', '.join(RELATIONS)}")
        return v

    @model_validator(mode="after")
    def _fields(self, info: ValidationInfo) -> RelationSpec:
        anchors = info.context.get("anchors") if isinstance(info.context, dict) else None
        for f in _NEEDS[self.relation]:
            if getattr(self, f) is None:
                raise ValueError(f"{self.relation} needs {f!r}")
        for f, (kind, frame) in _ANCHOR_FIELDS.items():
            name = getattr(self, f)
            if name is None or anchors is None:
                continue
            if not anchors.has(name):
                raise ValueError(str(UnknownNameError("anchor", name[:60], anchors.anchors)))
            a = anchors.anchors[name]
            if (a.kind, a.frame) != (kind, frame):
                want = ", ".join(anchors.names(kind, frame))
                raise ValueError(f"{f} must be a {kind} of the {frame} frame ({want}); {name!r} is not")
        if self.min_m is not None and self.max_m is not None and self.min_m > self.max_m:
            raise ValueError(f"{self.relation}: min_m {self.min_m} is greater than max_m {self.max_m}")
        return self


class ConstraintReply(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    constraints: tuple[RelationSpec, ...] = Field(min_length=1, max_length=8)
    reason: str = Field(default="", max_length=1000)


def relation_from_spec(spec: RelationSpec, anchors: AnchorSet) -> Relation:
    """The :class:`Relation` a validated spec names, with the anchors' current values."""
    A = anchors
    w = spec.weight or 1.0
    ap, aa, tp, ta = spec.active_point, spec.active_axis, spec.target_point, spec.target_axis
    label = f"{spec.relation}({', '.join(x for x in (ap, aa, tp, ta) if x)})"
    k = spec.relation
    if k == "point_point":
        return PointPoint(A[ap], A[tp], spec.distance_m or 0.0, weight=w, label=label)  # type: ignore[index]
    if k == "point_plane":
        return PointPlane(A[ap], A[tp], A[ta], spec.min_m, spec.max_m, weight=w, label=label)  # type: ignore[index,arg-type]
    if k == "parallel":
        return Parallel(A[aa], A[ta], fold=spec.fold or 2, weight=w, label=label)  # type: ignore[index]
    if k == "perpendicular":
        return Perpendicular(A[aa], A[ta], weight=w, label=label)  # type: ignore[index]
    if k == "collinear":
        return Collinear(A[ap], A[aa], A[tp], A[ta], weight=w, label=label)  # type: ignore[index]
    if k == "above":
        r = spec.radius_m or 0.0
        return Above(A[ap], A[tp], spec.min_m, spec.max_m, r, weight=w, label=label)  # type: ignore[index,arg-type]
    lo, hi = float(spec.min_m), float(spec.max_m)  # type: ignore[arg-type]
    centre = A[tp] + np.array([0.0, 0.0, (lo + hi) / 2])  # type: ignore[index]
    return Inside(A[ap], centre, "cylinder", spec.radius_m or 0.0, (hi - lo) / 2, weight=w, label=label)  # type: ignore[index]


def parse_constraint_reply(data: dict[str, Any], anchors: AnchorSet, *, source: str, stage: str = "") -> ConstraintSet:
    """A :class:`ConstraintSet` from a model's JSON object; :class:`PlanValidationError` with the reason."""
    try:
        reply = ConstraintReply.model_validate(data, context={"anchors": anchors})
    except ValidationError as e:
        parts = []
        for err in e.errors()[:4]:
            loc = ".".join(str(x) for x in err["loc"]) or "reply"
            parts.append(f"{loc}: {err['msg'].removeprefix('Value error, ')}")
        raise PlanValidationError("invalid constraints: " + "; ".join(parts)) from None
    return ConstraintSet(tuple(relation_from_spec(s, anchors) for s in reply.constraints), source, stage)


def constraint_json_schema(anchors: AnchorSet) -> dict[str, Any]:
    """JSON schema of the reply in OpenAI's strict subset: every field required (nullable), enums for names."""

    def nullable_enum(values: Sequence[str]) -> dict[str, Any]:
        return {"anyOf": [{"type": "string", "enum": list(values)}, {"type": "null"}]}

    num = {"anyOf": [{"type": "number"}, {"type": "null"}]}
    props: dict[str, Any] = {
        "relation": {"type": "string", "enum": list(RELATIONS)},
        **{f: nullable_enum(anchors.names(kind, frame)) for f, (kind, frame) in _ANCHOR_FIELDS.items()},
        **{f: num for f in ("distance_m", "min_m", "max_m", "radius_m", "weight")},
        "fold": {"anyOf": [{"type": "integer", "enum": [1, 2, 4]}, {"type": "null"}]},
    }
    item = {"type": "object", "properties": props, "required": list(props), "additionalProperties": False}
    return {
        "type": "object",
        "properties": {"constraints": {"type": "array", "items": item}, "reason": {"type": "string"}},
        "required": ["constraints", "reason"],
        "additionalProperties": False,
    }


_RELATION_HELP = {
    "point_point": "active_point at distance_m (default 0) from target_point",
    "point_plane": "signed distance of active_point from the plane through target_point with normal target_axis "
    "lies in [min_m, max_m]",
    "parallel": "active_axis along target_axis; fold 1 = same sense, 2 = either sense, 4 = also at right angles",
    "perpendicular": "active_axis at right angles to target_axis",
    "collinear": "the line through active_point along active_axis is the line through target_point along target_axis",
    "above": "active_point within radius_m of the vertical through target_point, min_m..max_m above it",
    "inside": "active_point inside the vertical cylinder of radius_m around target_point, min_m..max_m above it",
}


def constraint_system_prompt(anchors: AnchorSet, schema: dict[str, Any]) -> str:
    import json

    lines = [
        "You choose geometric constraints for one stage of a robot manipulation. The robot will solve for the pose "
        "of the held (active) object that satisfies them. Use only the relations and anchor names listed; reply "
        "with the JSON object only.",
        "Relations:",
        *(f"- {k}: {v}" for k, v in _RELATION_HELP.items()),
        "Anchors (points and directions; 'object' = on the held object, 'world' = in the scene), drawn and "
        "labelled on the image:",
        *(f"- {a.name} ({a.kind}, {a.frame}): {a.description}" for a in anchors.anchors.values()),
        "Lengths are metres. JSON schema of the reply: " + json.dumps(schema, separators=(",", ":")),
    ]
    return "\n".join(lines)


class _Client(Protocol):
    def chat_validated(
        self,
        messages: Sequence[dict[str, Any]],
        schema: dict[str, Any],
        parse: Callable[[dict[str, Any]], Any],
        *,
        name: str,
    ) -> Any: ...


class VLMConstraintGenerator:
    """Asks a VLM which relations to use (see the module doc).

    ``client``: a :class:`~dualmanip.semantic.vlm.VLMClient` (anything with its ``chat_validated``)."""

    def __init__(self, client: _Client, *, model_name: str = "vlm") -> None:
        self.client = client
        self._model = getattr(getattr(client, "config", None), "model", model_name)

    @property
    def name(self) -> str:
        return f"vlm:{self._model}"

    def generate(self, stage: Stage, anchors: AnchorSet, image: np.ndarray | None = None) -> ConstraintSet:
        from dualmanip.semantic.vlm import image_data_uri

        schema = constraint_json_schema(anchors)
        text = f"Stage intent: {stage.describe()}."
        user: str | list[dict[str, Any]] = text
        if image is not None:
            user = [
                {"type": "text", "text": text + " The image shows the scene with the anchors drawn on it."},
                {"type": "image_url", "image_url": {"url": image_data_uri(image)}},
            ]
        messages: list[dict[str, Any]] = [
            {"role": "system", "content": constraint_system_prompt(anchors, schema)},
            {"role": "user", "content": user},
        ]

        def parse(data: dict[str, Any]) -> ConstraintSet:
            return parse_constraint_reply(data, anchors, source=self.name, stage=stage.describe())

        return self.client.chat_validated(messages, schema, parse, name="dualmanip_constraints")


GENERATORS: dict[str, Callable[..., ConstraintGenerator]] = {
    "embedded": EmbeddedConstraintGenerator,
    "vlm": VLMConstraintGenerator,
}


def get_constraint_generator(name: str, **kwargs: Any) -> ConstraintGenerator:
    if name not in GENERATORS:
        raise UnknownNameError("constraint generator", name, GENERATORS)
    return GENERATORS[name](**kwargs)
