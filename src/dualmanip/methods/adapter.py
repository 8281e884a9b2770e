"""What a method supplies to the shared interaction loop: its adaptation, and nothing else.

Every method — DualManip and each baseline — is the one loop of :mod:`dualmanip.methods.interaction`
around an :class:`Adapter`. The loop does the rest the same way for all of them: the semantic path, the
plan's re-check, blind frames, unchanged-scene and deadband re-checks, feasibility and the gate, the
failure count that triggers a re-plan, back-off, placement and grasp-loss recovery. The adapter turns a
camera frame into a proposed grasp with a confidence (:class:`Proposal`), a refusal with its reason
(:class:`Lost`), or nothing new (None).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from dualmanip.methods.semantic_job import SemanticResult
from dualmanip.types import FloatArray, Observation

if TYPE_CHECKING:
    from dualmanip.methods.interaction import InteractionMethod


class Proposal(NamedTuple):
    """An adapted grasp and what it was built on: TCP pose (4, 4, world), the object cloud (N, 3, world)
    the feasibility check sees, its grounded-region flags (N,) bool, and a confidence in [0, 1]."""

    T_world_grasp: FloatArray
    object_points_m: FloatArray
    in_region: np.ndarray
    confidence: float = 1.0


class Lost(NamedTuple):
    """This frame's adaptation failed (tracking lost, an unreliable transfer); counts towards a re-plan."""

    reason: str


Adaptation = Proposal | Lost | None


def carry_region(region_ref_m: FloatArray, T_now_ref: FloatArray, points_m: FloatArray, radius_m: float) -> np.ndarray:
    """(N,) bool: observed ``points_m`` within ``radius_m`` of the reference region points moved by the
    tracked rigid motion ``T_now_ref`` (4, 4) — the grounded region carried without re-segmenting it."""
    if len(region_ref_m) == 0 or len(points_m) == 0:
        return np.zeros(len(points_m), bool)
    moved = region_ref_m @ T_now_ref[:3, :3].T + T_now_ref[:3, 3]
    d, _ = cKDTree(moved).query(points_m, distance_upper_bound=radius_m)
    return np.isfinite(d)


class Adapter:
    """One method's adaptation mechanism. ``loop`` (set by :meth:`attach`) is the interaction loop it runs
    in: its context, catalogue entry, the plan being pursued and the frame's object view
    (``loop.current_view(obs)``, segmented once per frame and charged to the frame's work)."""

    name: str
    #: The prefix of this adapter's work kinds in a latency profile (``<work_name>.adapt``, ``.anchor``);
    #: methods that do the same local work share it (CLEA with either model).
    work_name: ClassVar[str | None] = None
    #: True: the adaptation is geometric tracking, and each of its verdicts is an adaptation (latency and
    #: update counts). False: it records its own adaptations (CLEA's model calls; open loop has none).
    tracks_geometry: ClassVar[bool] = True

    @property
    def reads_colour(self) -> bool:
        """Whether the object views this adapter is given need their points' colours."""
        return False

    loop: InteractionMethod

    @property
    def work_prefix(self) -> str:
        return self.work_name or self.name

    def attach(self, loop: InteractionMethod) -> None:
        """Called once per episode, after the plan is known (``loop.entry`` is the active object's)."""
        self.loop = loop

    def observe(self, obs: Observation) -> None:
        """Each new camera frame while the semantic path is pending (trackers keep up with the scene)."""

    def begin(self, result: SemanticResult, obs: Observation) -> None:
        """Anchor the adaptation on a (re)planned grasp: ``result.snapshot`` holds the frames it was planned on.
        Runs on the tracking worker when the plan arrives, charged as ``<name>.anchor``."""

    def adapt(self, obs: Observation, T_pursued: FloatArray | None) -> Adaptation:
        """One new camera frame while the arm heads for the grasp (``T_pursued``: the grasp it heads for,
        None while it holds still); see the module docstring."""
        raise NotImplementedError

    def replan_call_s(self) -> float | None:
        """Declared latency of a re-plan's model call (None: measured); the first plan always uses
        ``ctx.latency.vlm_call_s`` so every method starts from the same plan at the same time."""
        return self.loop.ctx.latency.vlm_call_s

    def wants_hold(self) -> bool:
        """True to stop the arm now (until the next approved grasp arrives)."""
        return False

    def finish(self) -> None:
        """End of episode: release threads or other resources."""
