"""One class for why an episode failed: how the method ended when that stopped it (no grasp found,
updates refused, the grasp missed or lost, no release pose), else the referee's class of the verdict
(a simulated task's ``SuccessResult.failure``: placement off, on the rim, seated short, across the slot,
tilted, not released, still moving)."""

from __future__ import annotations

from collections.abc import Mapping

# A method's end (its failure reason, in order of precedence) → the class.
METHOD_FAILURES = (
    ("planner failed", "planner failed"),
    ("semantic path produced no feasible grasp", "no grasp found"),
    ("no release pose", "no release pose"),
    ("object lost during the carry", "grasp lost"),
    ("slipped out of the gripper", "grasp lost"),
    ("closed on nothing", "grasp missed"),
    ("did not settle while closing", "grasp missed"),
    ("lost or infeasible updates", "updates refused"),
    ("unreliable geometric updates", "updates refused"),
    ("place failed", "place failed"),
    ("did not converge", "motion timed out"),
)


def classify(
    success: bool, method_status: str, verdict_failure: str = "", timeline: Mapping[str, float | None] | None = None
) -> str:
    """One failed episode's class ("" for a success). ``timeline``: the episode's milestones, when known
    (an object lost from the hand and never released is a lost grasp, whatever it then landed on)."""
    if success:
        return ""
    if method_status == "crashed":
        return "crashed"
    for needle, cls in METHOD_FAILURES:
        if needle in method_status:
            return cls
    released = timeline is None or timeline.get("released_s") is not None
    if timeline is not None and timeline.get("lost_s") is not None and not released:
        return "grasp lost"
    if verdict_failure and released:
        return verdict_failure
    if method_status == "episode time limit":
        return "time limit"
    return verdict_failure or "other"
