"""CLEA-like baseline: agentic verification and semantic re-planning, no geometric tracking
(paper, "Baselines" (3); its latency: 6.376 s per adaptation with GPT, 4.329 s with a local Qwen3.5-2B).

While the arm heads for the grasp, CLEA keeps one model call in flight at a time. Each time the previous
call has returned it submits a **verification** call: the model is shown the current observation and the
one the current grasp was planned on, and judges whether the plan still holds. If it does not, CLEA
**re-plans**: the semantic path runs again on the observation at hand (snapshot → grounding → initial
grasp: a second model call). A verification + re-plan cycle is charged the paper's measured adaptation
latency in total, half per call (``profile="gpt"``: ``ctx.latency.vlm_call_s`` = 6.376 s;
``profile="qwen"``: ``ctx.latency.local_vlm_call_s`` = 4.329 s), so a re-planned grasp
reaches the robot two calls after the change was seen — by then the scene may have moved on. That is the
behaviour being measured. The new grasp is checked on the latest scene and approved by the gate like any
other; adaptation latency is recorded per verification + re-plan (the charged time from the verified
observation to the new plan).

While a verification is in flight the arm keeps going to the last approved grasp: nothing says the plan is
wrong yet, and stopping for every routine check would make CLEA slower than its own model. Once a
verification has said the plan no longer holds the arm **holds still** until the re-plan arrives: the
agent knows its target is stale, and driving the open gripper at where the object used to be risks
sweeping it away (CLEA's executor likewise stops an action its critic has rejected).

The embedded verifier (:class:`EmbeddedVerifier`) stands in for the model's judgement: from the
segmenter's object mask on both observations it compares the object cloud's centroid (moved more than
``max_shift_m``, 2 cm) and its principal axis (turned more than ``max_turn_deg``, 10°; only for elongated
clouds, where the axis is defined). A real VLM verifier plugs in through :class:`PlanVerifier`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, NamedTuple, Protocol

import numpy as np

from dualmanip.errors import ConfigError
from dualmanip.interaction.feasibility import FeasibilityChecker
from dualmanip.methods.adapter import Adaptation, Adapter, Proposal
from dualmanip.methods.semantic_job import SemanticResult
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.runtime.async_worker import AsyncWorker
from dualmanip.runtime.occupancy import AdaptationRecord
from dualmanip.types import FloatArray, Observation

if TYPE_CHECKING:
    from dualmanip.methods.interaction import InteractionMethod

Profile = Literal["gpt", "qwen"]


class PlanCheck(NamedTuple):
    """A verifier's judgement: does the plan still hold, the centroid shift (m), the axis turn (deg, None
    when the axis is undefined) and a one-line reason."""

    holds: bool
    shift_m: float
    turn_deg: float | None
    reason: str


class PlanVerifier(Protocol):
    def verify(self, planned_m: FloatArray, current_m: FloatArray) -> PlanCheck:
        """Compare the object cloud (N, 3, world) the plan was made on with the current one (M, 3)."""
        ...


@dataclass(frozen=True)
class EmbeddedVerifier:
    """The stand-in for the VLM's judgement (see the module docstring)."""

    max_shift_m: float = 0.02
    max_turn_deg: float = 10.0
    min_elongation: float = 1.5  # the principal axis counts only when sqrt(λ1/λ2) is at least this
    min_points: int = 30  # fewer visible: the object cannot be judged and the plan is kept

    def verify(self, planned_m: FloatArray, current_m: FloatArray) -> PlanCheck:
        if len(current_m) < self.min_points or len(planned_m) < self.min_points:
            return PlanCheck(True, float("nan"), None, "object hardly visible: plan kept")
        shift = float(np.linalg.norm(current_m.mean(0) - planned_m.mean(0)))
        a, b = _principal_axis(planned_m, self.min_elongation), _principal_axis(current_m, self.min_elongation)
        turn = None if a is None or b is None else float(np.degrees(np.arccos(min(1.0, abs(float(a @ b))))))
        moved, turned = shift > self.max_shift_m, turn is not None and turn > self.max_turn_deg
        if moved or turned:
            parts = ([f"moved {shift * 100:.1f} cm"] if moved else []) + ([f"turned {turn:.0f}°"] if turned else [])
            return PlanCheck(False, shift, turn, "object " + " and ".join(parts))
        return PlanCheck(True, shift, turn, "plan holds")


def _principal_axis(points_m: FloatArray, min_elongation: float) -> FloatArray | None:
    """Unit first principal axis (3,), or None for a cloud too round for one."""
    vals, vecs = np.linalg.eigh(np.cov((points_m - points_m.mean(0)).T))
    if vals[1] <= 0 or np.sqrt(vals[2] / vals[1]) < min_elongation:
        return None
    return vecs[:, 2]


@dataclass(frozen=True)
class CLEAConfig:
    verifier: EmbeddedVerifier = field(default_factory=EmbeddedVerifier)


class CLEA(Adapter):
    name = "clea"
    work_name = "clea"  # either model: the same local work
    tracks_geometry = False

    def __init__(
        self, config: CLEAConfig = CLEAConfig(), *, profile: Profile = "gpt", verifier: PlanVerifier | None = None
    ) -> None:
        if profile not in ("gpt", "qwen"):
            raise ConfigError(f"CLEA profile must be 'gpt' or 'qwen', got {profile!r}")
        self.profile = profile
        self.name = "clea" if profile == "gpt" else "clea-qwen"
        self.verifier: PlanVerifier = verifier or config.verifier

    def _cycle_s(self) -> float | None:
        """The paper's measured latency of one adaptation (verification + re-planning): 6.376 s with GPT,
        4.329 s with a local Qwen3.5-2B (None: the measured wall time of a real endpoint)."""
        lat = self.loop.ctx.latency
        return lat.vlm_call_s if self.profile == "gpt" else lat.local_vlm_call_s

    def _call_s(self) -> float | None:
        """One of the cycle's two calls (verify, re-plan): half the cycle each, so an adaptation costs the
        paper's Table III figure in total."""
        c = self._cycle_s()
        return None if c is None else c / 2

    def replan_call_s(self) -> float | None:
        return self._cycle_s()  # a re-plan after a failed pick is a full cycle of CLEA's own model

    # -- hooks -------------------------------------------------------------------------------------------------
    def attach(self, loop: InteractionMethod) -> None:
        super().attach(loop)
        self._calls: AsyncWorker[object] = AsyncWorker("clea", sequenced=loop.model.sequenced)
        self._generation, self._n_verify, self._n_broken = 0, 0, 0
        self._in_flight, self._hold = False, False
        # The model calls' own checker (its own MjData): a re-plan may run while the loop's worker is busy.
        self._call_checker = FeasibilityChecker(ArmKinematics(loop.kin.model), loop.config.feasibility)

    def begin(self, result: SemanticResult, obs: Observation) -> None:
        self._generation += 1  # calls about an older plan are ignored when they return
        self._in_flight, self._hold = False, False
        self._planned_m = result.snapshot.view.points_m
        self._verified_at_s = obs.time_s

    def wants_hold(self) -> bool:
        return self._hold

    def adapt(self, obs: Observation, T_pursued: FloatArray | None) -> Adaptation:
        proposal = self._collect(obs)
        if proposal is not None:
            return proposal
        if not self._in_flight and self._hold:
            self._submit_replan(obs)  # the last re-plan failed: try again
        elif not self._in_flight:
            self._submit_verification(obs)
        if self.loop.pursuing is None and not self._hold:
            return self.loop.planned_proposal(obs)  # the plan was refused on an earlier frame: check it again
        return None

    def finish(self) -> None:
        self._calls.close()
        self.loop.stats.notes.append(
            f"{self._n_verify} verification calls returned, {self._n_broken} found the plan broken"
        )

    # -- model calls -------------------------------------------------------------------------------------------
    def _submit_verification(self, obs: Observation) -> None:
        planned, current, verifier = self._planned_m, self.loop.current_view(obs).points_m, self.verifier
        self._calls.submit(
            lambda: verifier.verify(planned, current),
            input_time_s=obs.time_s,
            declared_latency_s=self._call_s(),
            label=f"verify:{self._generation}",
        )
        self._in_flight = True

    def _submit_replan(self, obs: Observation) -> None:
        job = self.loop.semantic_job(obs, self._call_checker)
        self._calls.submit(
            job, input_time_s=obs.time_s, declared_latency_s=self._call_s(), label=f"replan:{self._generation}"
        )
        self._in_flight = True

    def _collect(self, obs: Observation) -> Proposal | None:
        """Handle the calls that have returned; a new plan's grasp when a re-plan arrived."""
        out = None
        for r in self._calls.poll(obs.time_s):
            kind, gen = r.label.split(":")
            if int(gen) != self._generation:
                continue
            self._in_flight = False
            if r.error is not None:
                self.loop.event(obs.time_s, f"{kind} call failed: {r.error}")  # a failed re-plan is retried
                continue
            if kind == "verify":
                self._n_verify += 1
                check = r.value
                assert isinstance(check, PlanCheck)
                if not check.holds:
                    self._n_broken += 1
                    self.loop.event(obs.time_s, f"verification: {check.reason}; re-planning, arm held")
                    self._hold, self._verified_at_s = True, r.input_time_s
                    self._submit_replan(obs)
            else:
                result = r.value
                assert isinstance(result, SemanticResult)
                self.loop.stats.replans += 1
                lat = r.ready_time_s - self._verified_at_s
                self.loop.stats.adaptation_latency_s.append(lat)
                self.loop.adaptations.append(
                    AdaptationRecord(self._verified_at_s, self._verified_at_s, r.ready_time_s, lat, "replanned")
                )
                self.loop.event(
                    obs.time_s, f"re-plan arrived {r.ready_time_s - self._verified_at_s:.2f} s after the check"
                )
                self.loop.result, self._planned_m, self._hold = result, result.snapshot.view.points_m, False
                out = self.loop.planned_proposal(obs)
        return out
