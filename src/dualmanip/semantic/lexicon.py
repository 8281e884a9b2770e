"""The embedded planner's words: verb families and their inflections, stop words, tokens, stems, typo
tolerance, and how a phrase's words hit an object's or a region's names in the catalogue."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from dualmanip.errors import PlanningError
from dualmanip.scene import ObjectEntry, Region

GRASP, PLACE, INSERT, FIT = "grasp", "place", "insert", "fit"

_VERB_BASES = {
    GRASP: "pick grab grasp take lift hold seize collect fetch get",
    PLACE: "put place drop set move transfer lay deposit toss throw bring carry relocate mount attach fix fasten "
    "position stand rest load pop dump leave stow return settle hang screw bolt clip secure",
    INSERT: "insert reinsert plug slot socket",
    FIT: "install fit push slide press snap seat",
}
_IRREGULAR_TEXT = (
    "put:putting set:setting lay:laid stand:stood take:took,taken bring:brought get:got,gotten throw:threw,thrown "
    "slide:slid hold:held fit:fitted,fitting drop:dropped,dropping plug:plugged,plugging slot:slotted,slotting "
    "grab:grabbed,grabbing snap:snapped,snapping pop:popped,popping leave:left"
)
_IRREGULAR = {b: forms.split(",") for b, forms in (pair.split(":") for pair in _IRREGULAR_TEXT.split())}
_INTRANSITIVE = {"go", "goes", "went", "gone", "going", "belong", "belongs"}  # verbs only before a relation


def _inflections(base: str) -> set[str]:
    forms = {base, base + "s", base + "es", base + "ed", base + "ing"}
    if base.endswith("e"):
        forms |= {base + "d", base[:-1] + "ing"}
    return forms | set(_IRREGULAR.get(base, ()))


_VERBS: dict[str, str] = {f: fam for fam, bases in _VERB_BASES.items() for b in bases.split() for f in _inflections(b)}
_VERBS.pop("left")  # "to the left of" is a relation, not "leave"

# Relation phrases by kind: destinations (in/on/to/at/between), "by" (the grasp region), "source" (where it
# comes from: skipped) and None (relations with no constraint in this benchmark: refused by name).
_RELATIONS: dict[str | None, str] = {
    "between": "in between|between",
    "on": "on top of|onto|on to|upon|atop|on",
    "in": "into|in to|inside of|inside|within|in",
    "to": "to|towards|toward",
    "at": "at",
    "by": "by",
    "source": "from|off|out of",
    None: "next to|close to|beside|besides|near|nearby|under|underneath|below|beneath|behind|above|over|in front of|"
    "left of|right of|to the left of|to the right of|on the left of|on the right of|around|across|along|against|"
    "outside|away from|beyond",
}
_MARKERS = sorted(
    ((tuple(m.split()), kind) for kind, ms in _RELATIONS.items() for m in ms.split("|")), key=lambda m: -len(m[0])
)
_DESTINATIONS = {"in", "on", "to", "at", "between"}
_CONJ = {"and", "then", ",", ";", "&"}
_DETERMINERS = {"the", "a", "an", "its", "their", "this", "that", "his", "her", "my", "your", "our", "each"}
_PRONOUNS = {"it", "them", "this", "that", "itself"}
_FILLER_WORDS = (
    "of please kindly could can would will shall should must may might you i we me us want need like lets let robot "
    "now just ahead carefully gently slowly quickly properly correctly securely firmly neatly so is are be been being "
    "was make sure also ok okay hey thanks thank there here up down back away all way with for try do very these "
    "those some any location place spot position area site point part on in into onto at to inside by from"
)
_STOP = _DETERMINERS | _PRONOUNS | _CONJ | set(_FILLER_WORDS.split())
_GENERIC = {"thing", "object", "item", "piece", "one", "stick", "figure", "figurine", "toy", "model", "unit"}
_SLOT_CUES = {"slot", "socket", "port", "hole", "receptacle", "jack", "header", "bay"}
_CONNECTOR_CUES = {"connector", "contact", "pin", "plug", "tab", "tongue"}


def _tokens(text: str) -> list[str]:
    text = re.sub(r"['’]s\b", "", text.lower())
    text = re.sub(r"(?<=[a-z0-9])-(?=[a-z0-9])", "", re.sub(r"['’]", "", text))
    return re.findall(r"[a-z0-9]+|[,;&]", text)


def _stem(w: str) -> str:
    if len(w) > 5 and w.endswith("ing"):
        return w[:-3]
    if len(w) > 4 and w.endswith("ies"):
        return w[:-3] + "y"
    if len(w) > 4 and w.endswith("ed"):
        return w[:-2]
    if len(w) > 4 and w.endswith(("ches", "shes", "xes", "sses")):
        return w[:-2]
    if len(w) > 3 and w.endswith("s") and not w.endswith(("ss", "us", "is")):
        return w[:-1]
    return w


def _content(tokens: Sequence[str]) -> list[str]:
    return [_stem(t) for t in tokens if t not in _STOP]


def _edits(a: str, b: str) -> int:
    """Optimal-string-alignment distance (insert, delete, substitute, swap neighbours)."""
    prev2: list[int] = []
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i] + [0] * len(b)
        for j, cb in enumerate(b, 1):
            cur[j] = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb))
            if i > 1 and j > 1 and ca == b[j - 2] and a[i - 2] == cb:
                cur[j] = min(cur[j], prev2[j - 2] + 1)
        prev2, prev = prev, cur
    return prev[-1]


def _same(a: str, b: str) -> bool:
    if a == b:
        return True
    if min(len(a), len(b)) < 5 or abs(len(a) - len(b)) > 2:
        return False
    return _edits(a, b) <= (2 if min(len(a), len(b)) >= 9 else 1)


def _matched(phrase: Sequence[str], name: Sequence[str]) -> set[int]:
    """Indices of ``phrase`` words that match some word of ``name``."""
    return {i for i, p in enumerate(phrase) if any(_same(p, c) for c in name)}


def _q(tokens: Sequence[str] | str) -> str:
    text = tokens if isinstance(tokens, str) else " ".join(tokens)
    return repr(text if len(text) <= 60 else text[:57] + "...")


@dataclass(frozen=True)
class _Hit:
    entry: ObjectEntry
    region: Region | None
    explained: int  # phrase words explained by the object's name and the region's name
    full: bool  # a whole name/alias (or region name) appears in the phrase
    named: int  # phrase words explained by the object's own name: "the RAM slot" object beats a region so named
    loose: int  # phrase words explained when the region's description counts too
    hint: int  # last tie-breaker: words the region shares with the active object

    @property
    def key(self) -> tuple[int, bool, int, int, int]:
        return self.explained, self.full, self.named, self.loose, self.hint


def _name_hit(phrase: list[str], entry: ObjectEntry) -> tuple[set[int], bool, bool] | None:
    """Best (explained indices, full, acceptable) of ``phrase`` against the entry's name and aliases."""
    best: tuple[set[int], bool, bool] | None = None
    for name in (entry.name, *entry.aliases):
        words = _content(_tokens(name))
        got = _matched(phrase, words)
        if not words or not got:
            continue
        full = len({j for j, c in enumerate(words) if any(_same(c, p) for p in phrase)}) == len(words)
        inside = all(phrase[i] in _GENERIC for i in range(len(phrase)) if i not in got)
        cand = (got, full, full or inside)
        if best is None or (len(got), full) > (len(best[0]), best[1]):
            best = cand
    return best


def _words(*texts: str) -> set[str]:
    return {w for t in texts for w in _content(_tokens(t))}


def _affinity(region: Region, active: ObjectEntry | None) -> int:
    if active is None:
        return 0
    mine = _words(active.name, *active.aliases, active.description)
    return sum(any(_same(w, m) for m in mine) for w in _words(region.name, region.description))


def _hits(phrase: list[str], entries: Sequence[ObjectEntry], active: ObjectEntry | None) -> list[_Hit]:
    hits = []
    for e in entries:
        obj = _name_hit(phrase, e)
        if obj is not None and obj[2]:
            hits.append(_Hit(e, None, len(obj[0]), obj[1], len(obj[0]), len(obj[0]), 0))
        for r in e.regions:
            words = _content(_tokens(r.name))
            got = _matched(phrase, words)
            if not got:
                continue
            used = got | (obj[0] if obj else set())
            loose = used | _matched(phrase, _content(_tokens(r.description)))
            full = all(any(_same(c, phrase[i]) for i in got) for c in words)
            inside = all(phrase[i] in _GENERIC for i in range(len(phrase)) if i not in loose)
            if not (full or inside or (obj is not None and obj[2])):
                continue
            named = len(obj[0]) if obj else 0
            hits.append(_Hit(e, r, len(used), full or bool(obj and obj[1]), named, len(loose), _affinity(r, active)))
    return hits


def _best(hits: list[_Hit], what: str) -> _Hit | None:
    if not hits:
        return None
    top = max(h.key for h in hits)
    best = [h for h in hits if h.key == top]
    if len({h.entry.name for h in best}) == 1 and any(h.region for h in best):
        best = [h for h in best if h.region]  # "the astronaut figurine": the object's region so named
    if len({h.entry.name for h in best}) > 1 or len({h.region for h in best}) > 1:
        options = " or ".join(repr(f"{h.entry.name}" + (f" ({h.region.name})" if h.region else "")) for h in best)
        raise PlanningError(f"{what} is ambiguous: it could be {options}; name it more precisely")
    return best[0]
