"""Evaluating the geometric path: contact-transfer error against ground truth, golden outputs, latency."""

from __future__ import annotations

from dualmanip.geometric.checkpoint import Checkpoint
from dualmanip.geometric.readout import ObjectKind


def object_kind(ck: Checkpoint) -> ObjectKind | None:
    """The kind (rigid, articulated, deformable) of the object a checkpoint was trained on, from its task's
    catalogue; None when the checkpoint names no task it can be found in."""
    from dualmanip.errors import DualManipError
    from dualmanip.sim.tasks.registry import get_task

    task = (ck.extra or {}).get("task")
    if not isinstance(task, str):
        return None
    try:
        return get_task(task).catalogue().get(ck.object).kind
    except DualManipError:
        return None
