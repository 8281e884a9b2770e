"""An episode's timeline: when the plan arrived, the first grasp was approved, the change happened, ….

The interaction loop marks the method's milestones; the episode runner adds the world's (the scene
change, the grasp). Listeners (the simulator's perturber) hear each milestone as it is marked, so a
single change can start *during execution* — once the arm is committed to its approach of an approved
grasp — and never before a plan exists. Times are simulated seconds; a milestone never reached is None.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numpy as np

from dualmanip.types import FloatArray

Listener = Callable[[str, float, "FloatArray | None"], None]


@dataclass
class Timeline:
    """First times (s) of each milestone; see the module docstring."""

    plan_ready_s: float | None = None  # the first semantic result with a plan and a grasp
    first_grasp_approved_s: float | None = None  # the gate first approved a grasp the arm then pursued
    approach_started_s: float | None = None  # the arm first moved towards an approved grasp
    change_started_s: float | None = None  # the scene change began (simulation: the perturber)
    change_ended_s: float | None = None  # … and ended
    grasped_s: float | None = None  # both pads first touched the object (simulation: the referee)
    # the gripper began to open at the placement's release pose; its pose payload is (2, 4, 4): the planned
    # T_world_tcp of the release and T_world_object, the object frame the in-hand estimate fitted
    released_s: float | None = None
    # a compliant insertion found its way blocked (payload as ``released``'s: the plan it was pressing to)
    insertion_blocked_s: float | None = None
    lost_s: float | None = None  # the object was first found gone from the hand during the carry
    _listeners: list[Listener] = field(default_factory=list, repr=False, compare=False)

    def subscribe(self, listener: Listener) -> None:
        """``listener(name, time_s, pose | None)`` on every milestone marked for the first time (``pose``:
        the grasp's ``T_world_tcp`` (4, 4), or ``released``'s and ``insertion_blocked``'s (2, 4, 4) plan)."""
        self._listeners.append(listener)

    def mark(self, name: str, time_s: float, pose: FloatArray | None = None) -> None:
        """Set milestone ``name`` (a field without ``_s``) at ``time_s`` unless it is set already."""
        key = f"{name}_s"
        if key not in self.names():
            raise KeyError(f"unknown milestone {name!r}")
        if getattr(self, key) is not None:
            return
        setattr(self, key, round(float(time_s), 6))
        payload = None if pose is None else np.array(pose, float)
        for listener in self._listeners:
            listener(name, float(time_s), payload)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls) if not f.name.startswith("_"))

    def to_dict(self) -> dict[str, float | None]:
        return {n: getattr(self, n) for n in self.names()}
