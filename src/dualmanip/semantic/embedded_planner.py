"""Embedded planner: a rule-based parser of manipulation instructions, grounded in the scene's catalogue.

It stands in for the VLM's task parsing and needs no model. After lower-casing, dropping punctuation,
possessives, politeness ("could you … please") and articles, it reads

    [GRASP-VERB X [by|at REGION] (and|then|,)]  VERB X [by|at REGION]  RELATION TARGET

* VERB picks the action family: put/place/drop/set/move/transfer/lay/mount/attach/… → ``place``;
  insert/plug/slot/socket → ``insert``; install/fit/push/slide/press/snap/seat → ``insert`` with "into/in",
  ``place`` with "on/onto/to"; pick/grab/grasp/take/lift/… → a grasp-only plan unless a destination
  follows. A place verb with "into/in" a region named like a slot/socket/port is an insertion.
* RELATION is into/in/inside/within, onto/on/on top of, to/towards/at, or ``between A and B``
  (→ ``position_between``). Relations this benchmark has no constraint for (next to, under, behind, …) are
  refused by name, never approximated.
* X may be "it" when a grasp clause names the object ("pick up the snake and drop it in the bowl"), or come
  before the verb ("the fan should be mounted on the chassis").

Grounding matches phrase words against every object's name and aliases, and against region names (with
region descriptions and the active object's names as tie-breakers), using stems (mounting → mount,
figurines → figurine) and a one-edit typo allowance for words of five letters or more. Unmatched filler
words ("soft", "little", "thing") are tolerated when a name is fully present; a phrase with no match is
an error that lists the scene's objects. Region phrases may name a region without its object ("into the
RAM slot", "on its mounting location"): the object owning the region becomes the passive object; a phrase
that names an object outright beats another object's region of the same name.

Conventions: the grasp region defaults to the active object's **first** region (catalogues list the grasp
region first); an unnamed passive region is the object's only region, else the region sharing the most
words with the active object's names (the chassis' "fan mount" for the fan), else none (whole object).
Everything that cannot be parsed raises :class:`~dualmanip.errors.PlanningError` with a one-line reason.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dualmanip.errors import PlanningError
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.semantic.lexicon import (
    _CONJ,
    _CONNECTOR_CUES,
    _DESTINATIONS,
    _DETERMINERS,
    _INTRANSITIVE,
    _MARKERS,
    _PRONOUNS,
    _SLOT_CUES,
    _STOP,
    _VERBS,
    FIT,
    GRASP,
    INSERT,
    PLACE,
    _affinity,
    _best,
    _content,
    _hits,
    _matched,
    _name_hit,
    _q,
    _tokens,
)
from dualmanip.semantic.plan import Plan, validate_plan


def _ground_active(tokens: list[str], catalogue: Catalogue) -> tuple[ObjectEntry, Region | None]:
    phrase = _content(tokens)
    if not phrase:
        raise PlanningError(f"{_q(tokens)} does not name an object; objects: {', '.join(catalogue.names)}")
    hits = [h for h in _hits(phrase, catalogue.objects, None) if h.region is None]
    movable = [h for h in hits if h.entry.manipulable]
    hit = _best(movable or hits, f"the object {_q(tokens)}")
    if hit is None:
        raise PlanningError(f"no object in the scene matches {_q(tokens)}; objects: {', '.join(catalogue.names)}")
    # Words left over may name a part of it: "the middle of the snake".
    rest = [w for i, w in enumerate(phrase) if i not in (_name_hit(phrase, hit.entry) or (set(),))[0]]
    return hit.entry, _region_of(hit.entry, rest) if rest else None


def _region_of(entry: ObjectEntry, phrase: list[str]) -> Region | None:
    scored = [(len(_matched(phrase, _content(_tokens(r.name)))), r) for r in entry.regions]
    top = max((s for s, _ in scored), default=0)
    best = [r for s, r in scored if s == top and s > 0]
    return best[0] if len(best) == 1 else None


def _ground_grasp_region(tokens: list[str], entry: ObjectEntry, catalogue: Catalogue, *, strict: bool) -> Region | None:
    phrase = _content(tokens)
    if not phrase:
        return None
    region = _region_of(entry, phrase)
    if region is not None:
        return region
    others = [o for o in catalogue.objects if o is not entry]
    if any(h.region is None for h in _hits(phrase, others, entry)):
        if strict:
            raise PlanningError(
                f"{_q(tokens)} names another object, not a part of the {entry.name}; say where it goes with into/in/on"
            )
        return None  # "pick up the snake by the bowl": where it lies, not a part of it
    regions = ", ".join(r.name for r in entry.regions) or "none"
    raise PlanningError(f"the {entry.name} has no part matching {_q(tokens)}; its regions: {regions}")


def _ground_target(
    tokens: list[str], catalogue: Catalogue, active: ObjectEntry, insert_like: bool
) -> tuple[ObjectEntry, Region | None]:
    phrase = _content(tokens)
    others = [o for o in catalogue.objects if o is not active]
    names = ", ".join(o.name for o in others) or "none"
    if not phrase:
        raise PlanningError(f"{_q(tokens)} does not say where to put the {active.name}; objects: {names}")
    hit = _best(_hits(phrase, others, active), f"the target {_q(tokens)}")
    if hit is None:
        if _hits(phrase, [active], None):
            raise PlanningError(f"{_q(tokens)} is the object being moved; say where it should go (objects: {names})")
        raise PlanningError(f"no object in the scene matches {_q(tokens)}; objects: {names}")
    return hit.entry, hit.region or _default_region(hit.entry, active, insert_like)


def _default_region(entry: ObjectEntry, active: ObjectEntry, insert_like: bool) -> Region | None:
    if len(entry.regions) <= 1:
        return entry.regions[0] if entry.regions else None
    scored = [(_affinity(r, active) + (insert_like and _is_slot(r)), r) for r in entry.regions]
    top = max(s for s, _ in scored)
    best = [r for s, r in scored if s == top]
    return best[0] if top > 0 and len(best) == 1 else None


def _is_slot(region: Region | None) -> bool:
    return region is not None and bool(_SLOT_CUES & set(_content(_tokens(region.name))))


@dataclass
class _Clause:
    obj: list[str] = field(default_factory=list)  # the moved object's phrase
    region: list[str] = field(default_factory=list)  # its grasp region ("by the middle")
    relation: str | None = None  # in / on / to / at / between, or None without a destination
    target: list[str] = field(default_factory=list)  # what follows the relation


def _marker(tokens: list[str], i: int) -> tuple[int, str | None] | None:
    for words, kind in _MARKERS:
        if tuple(tokens[i : i + len(words)]) == words:
            return len(words), kind
    return None


def _split(tokens: list[str], *, grasp_only: bool) -> _Clause:
    c = _Clause()
    bucket = c.obj
    i = 0
    while i < len(tokens):
        m = _marker(tokens, i)
        if m is None:
            bucket.append(tokens[i])
            i += 1
            continue
        n, kind = m
        ahead = {mk[1] for j in range(i + n, len(tokens)) if (mk := _marker(tokens, j))}
        if grasp_only or kind == "by" or (kind == "at" and ahead & (_DESTINATIONS - {"at"})):
            bucket = [] if kind == "source" else c.region
        elif kind in _DESTINATIONS and kind != "between" and "between" in ahead:
            bucket = []  # "put the toy in position between A and B": the relation is 'between'
        elif kind in _DESTINATIONS:
            c.relation, c.target = kind, tokens[i + n :]
            for j in range(len(c.target)):  # "… in the bucket (holding it) by its head"
                if c.target[j] == "by":
                    c.target, c.region = c.target[:j], c.region + c.target[j + 1 :]
                    break
            middle = [t for t in c.target[:4] if t not in _DETERMINERS][:2]
            # "in the middle of A and B" means between A and B
            halfway = middle in (["middle", "of"], ["center", "of"], ["centre", "of"])
            if kind != "between" and halfway and any(t in _CONJ for t in c.target):
                c.relation, c.target = "between", c.target[c.target.index("of") + 1 :]
            return c
        elif kind == "source":
            bucket = []
        else:
            rel = " ".join(tokens[i : i + n])
            raise PlanningError(f"{rel!r} is not a relation this planner supports; use into/in/on/onto/to or between")
        i += n
    return c


def _verb_at(tokens: list[str], i: int) -> str | None:
    t = tokens[i]
    if i > 0 and tokens[i - 1] in _DETERMINERS:
        return None  # "the slot", "its mount": a noun
    if t in _INTRANSITIVE:
        return PLACE if i + 1 < len(tokens) and _marker(tokens, i + 1) else None
    return _VERBS.get(t)


_FILLER = _STOP - _DETERMINERS - _PRONOUNS - _CONJ


def _next_clause_verb(tokens: list[str], start: int) -> int | None:
    """Index of a verb after ``start`` that begins a new clause ("… and then carefully put …")."""
    for j in range(start, len(tokens)):
        if not _verb_at(tokens, j):
            continue
        k = j - 1
        while k >= start and j - k <= 3 and tokens[k] in _FILLER:
            k -= 1
        if k >= start and tokens[k] in _CONJ:
            return j
    return None


def parse_stages(instruction: str, catalogue: Catalogue) -> list[dict[str, Any]]:
    """The plan stages (as dicts for :func:`validate_plan`) for ``instruction``; raises PlanningError."""
    if len(instruction) > 2000:
        raise PlanningError(f"the instruction is {len(instruction)} characters; keep it to one sentence")
    tokens = _tokens(instruction)
    if not any(t.isalnum() for t in tokens):
        raise PlanningError("the instruction is empty; say what to move and where, e.g. 'put the snake into the bowl'")
    v1 = next((i for i in range(len(tokens)) if _verb_at(tokens, i)), None)
    if v1 is None:
        raise PlanningError(
            f"could not find an action verb in {_q(instruction)}; say e.g. 'put the <object> into the <container>'"
        )
    family = _VERBS.get(tokens[v1], PLACE)
    grasp: _Clause | None = None
    start = v1 + 1
    v2 = _next_clause_verb(tokens, start)
    if v2 is not None:
        if family != GRASP:
            raise PlanningError(
                f"{_q(instruction)} asks for more than one manipulation ({tokens[v1]!r}, {tokens[v2]!r}); give one"
            )
        grasp, start = _split(tokens[v1 + 1 : v2], grasp_only=True), v2 + 1
        family = _VERBS.get(tokens[v2], PLACE)
    main = _split(tokens[start:], grasp_only=False)
    if (extra := _next_clause_verb(main.target, 0)) is not None:
        raise PlanningError(f"{_q(instruction)} asks for more than one manipulation ({main.target[extra]!r}); give one")

    if grasp is not None:
        active, region = _ground_active(grasp.obj, catalogue)
        if _content(main.obj) and _ground_active(main.obj, catalogue)[0] is not active:
            raise PlanningError(f"{_q(instruction)} grasps the {active.name} but then moves another object")
        region_words = grasp.region + main.region
    else:
        subject = main.obj if _content(main.obj) else tokens[:v1]
        if not _content(subject):
            what = (
                "'it' does not say which object to move"
                if set(main.obj) & _PRONOUNS
                else "it does not say what to move"
            )
            raise PlanningError(f"{_q(instruction)}: {what}; name the object (objects: {', '.join(catalogue.names)})")
        active, region = _ground_active(subject, catalogue)
        region_words = main.region
    if region_words:
        region = _ground_grasp_region(region_words, active, catalogue, strict=grasp is None) or region
    first = {"action": "grasp", "active": {"name": active.name, "region": region.name if region else None}}

    if main.relation is None:
        if family == GRASP:
            return [first]
        raise PlanningError(f"{_q(instruction)} says what to move but not where; add e.g. 'into the <container>'")
    if main.relation == "between":
        passive = _ground_between(main.target, catalogue, active)
        action = "position_between"
    else:
        insert_like = family == INSERT or (family == FIT and main.relation == "in")
        entry, where = _ground_target(main.target, catalogue, active, insert_like)
        passive = [(entry, where)]
        if family == INSERT or (main.relation == "in" and (family == FIT or _is_slot(where))):
            action = "insert"
        else:
            action = "place"
    part = next((r for r in active.regions if _CONNECTOR_CUES & set(_content(_tokens(r.name)))), None)
    moved = {"name": active.name, "region": part.name if part and action == "insert" else None}
    refs = [{"name": e.name, "region": r.name if r else None} for e, r in passive]
    return [first, {"action": action, "active": moved, "passive": refs}]


def _ground_between(
    tokens: list[str], catalogue: Catalogue, active: ObjectEntry
) -> list[tuple[ObjectEntry, Region | None]]:
    parts: list[list[str]] = [[]]
    for t in tokens:
        if t in _CONJ:
            parts.append([])
        else:
            parts[-1].append(t)
    parts = [p for p in parts if _content(p)]
    if len(parts) != 2:
        raise PlanningError(f"'between' needs two objects ('between A and B'), got {_q(tokens)}")
    out = []
    for k, p in enumerate(parts):
        try:
            out.append(_ground_target(p, catalogue, active, False))
        except PlanningError:
            shared = p + parts[1 - k][-1:]  # "the monster and astronaut figurines": the head noun is shared
            out.append(_ground_target(shared, catalogue, active, False))
    if out[0][0] is out[1][0]:
        raise PlanningError(f"both sides of 'between' name the {out[0][0].name}; name two different objects")
    return out


@dataclass(frozen=True)
class EmbeddedPlanner:
    """Rule-based :class:`~dualmanip.semantic.planner.Planner` (no model, no images needed).

    ``declared_latency_s``: the latency the benchmark charges for this plan when it stands in for a model
    call (see :mod:`dualmanip.semantic.vlm` for the paper's figures); None charges the measured time.
    """

    declared_latency_s: float | None = None

    @property
    def name(self) -> str:
        return "embedded"

    def plan(self, instruction: str, catalogue: Catalogue, images: Sequence[np.ndarray] = ()) -> Plan:
        t0 = time.perf_counter()
        stages = parse_stages(instruction, catalogue)
        return validate_plan(
            {"stages": stages},
            catalogue,
            instruction=instruction[:2000],
            planner=self.name,
            latency_s=time.perf_counter() - t0,
            declared_latency_s=self.declared_latency_s,
        )
