"""The safety gate between decisions and the robot: nothing infeasible is ever commanded.

The runtime hands the pick primitive only :class:`ApprovedGrasp` objects, and only
:meth:`GraspGate.approve` can make one. It approves a grasp when the verdict

* was issued, unaltered, by this gate's :class:`~dualmanip.interaction.feasibility.FeasibilityChecker`
  (verdicts are signed, so a hand-made or edited one is refused),
* belongs to exactly this pose and opening (a hash of the rounded pose; the pose's 180° twin that the
  checker actually solved IK for is accepted too, and is the pose the approval carries),
* is feasible, and consistently so: every check ran and passed, no reasons, IK solutions present.

Every request, approved or not, is recorded in :attr:`GraspGate.log` and logged.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from dualmanip.interaction.feasibility import CHECKS, FeasibilityChecker, FeasibilityVerdict, grasp_key
from dualmanip.types import FloatArray

log = logging.getLogger(__name__)

_GATE_TOKEN = object()  # only this module holds it; ApprovedGrasp refuses to exist without it


@dataclass(frozen=True, eq=False)
class ApprovedGrasp:
    """A grasp that passed the feasibility check: TCP pose (4, 4, read-only), pre-close opening (m), the
    verdict that approved it (its IK solutions included) and the time it was approved (s)."""

    T_world_grasp: FloatArray
    opening_m: float
    verdict: FeasibilityVerdict
    issued_at_s: float
    _token: object = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self._token is not _GATE_TOKEN:
            raise TypeError("ApprovedGrasp is issued only by GraspGate.approve(); check the grasp and ask the gate.")


@dataclass(frozen=True, eq=False)
class GateRecord:
    """One request to the gate: when, which grasp, whether it was approved and why not."""

    time_s: float
    T_world_grasp: FloatArray
    opening_m: float
    approved: bool
    reasons: tuple[str, ...]


class GraspGate:
    def __init__(self, checker: FeasibilityChecker) -> None:
        self.checker = checker
        self._log: list[GateRecord] = []

    @property
    def log(self) -> tuple[GateRecord, ...]:
        """Every request so far, oldest first."""
        return tuple(self._log)

    def approve(
        self, T_world_grasp: FloatArray, opening_m: float, verdict: FeasibilityVerdict, time_s: float
    ) -> ApprovedGrasp | None:
        """An :class:`ApprovedGrasp` for this pose and opening, or None (rejection logged) when the verdict
        is infeasible, inconsistent, not this checker's, or was computed for another grasp."""
        T = _as_array(T_world_grasp)
        opening, t = _as_float(opening_m), _as_float(time_s)
        reasons = self._problems(T, opening, verdict, t)
        approved = None
        if not reasons:
            assert isinstance(verdict, FeasibilityVerdict) and opening is not None and t is not None
            T_ok = np.array(verdict.T_world_grasp, dtype=float)
            T_ok.setflags(write=False)
            approved = ApprovedGrasp(T_ok, opening, verdict, t, _GATE_TOKEN)
        t_log = t if t is not None else float("nan")
        o_log = opening if opening is not None else float("nan")
        self._log.append(GateRecord(t_log, T, o_log, approved is not None, tuple(reasons)))
        if approved is None:
            log.info("grasp rejected at t=%.3f s: %s", t_log, "; ".join(reasons))  # routine: every refused update
        else:
            log.info("grasp approved at t=%.3f s: TCP %s", t_log, np.round(approved.T_world_grasp[:3, 3], 3).tolist())
        return approved

    def _problems(self, T: FloatArray, opening_m: float | None, verdict: object, time_s: float | None) -> list[str]:
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            return [f"malformed grasp pose (shape {T.shape}; it must be a finite 4x4 transform)"]
        if opening_m is None or time_s is None:
            return ["malformed opening or time (each must be one finite number)"]
        if not isinstance(verdict, FeasibilityVerdict):
            return [f"no feasibility verdict (got {type(verdict).__name__})"]
        if not self.checker.verify(verdict):
            return ["the verdict was not issued, unaltered, by this gate's feasibility checker"]
        key = grasp_key(T, float(opening_m))
        if key not in (verdict.request_key, grasp_key(verdict.T_world_grasp, verdict.opening_m)):
            return ["the verdict belongs to another grasp (pose or opening differ from the one checked)"]
        if not verdict.feasible:
            return ["infeasible: " + "; ".join(verdict.reasons or ("no reason given",))]
        problems = [f"check {c!r} did not pass" for c in CHECKS if not verdict.checks.get(c, False)]
        if verdict.reasons:
            problems.append("the verdict lists failures: " + "; ".join(verdict.reasons))
        for name, q in (("grasp", verdict.q_grasp_rad), ("pre-grasp", verdict.q_pregrasp_rad)):
            if q is None or np.shape(q) != (7,) or not np.all(np.isfinite(q)):
                problems.append(f"no valid IK solution for the {name}")
        return problems


def _as_array(T: object) -> FloatArray:
    try:
        out = np.array(T, dtype=float)
    except (TypeError, ValueError):
        out = np.full((0,), np.nan)
    out.setflags(write=False)
    return out


def _as_float(x: object) -> float | None:
    try:
        v = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None
