"""DualManip on a recorded cell, commanding nothing (``dualmanip replay``): the way to check the system on
one's own cell before giving it the arm.

The semantic path runs on the first observation in which every calibrated camera has a frame (or the
first at or after ``grasp_at_s``): plan, segmentation and grounding, grasp initialisation inside the
grounded region with the feasibility check. Then the geometric path and the interaction module run on
every later observation: the correspondence to the template, the grasp's two contacts transferred and
the grasp rebuilt, then the interaction loop's own rules (blind frames, the unchanged scene, the
deadband), feasibility and the gate, as in a live episode but on every frame and off the clock. Nothing
is sent to a robot; the approved grasps are what the gate would have let through.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field

import numpy as np

from dualmanip.backends import Backends
from dualmanip.errors import DualManipError
from dualmanip.interaction.gate import ApprovedGrasp
from dualmanip.methods.adapter import Proposal
from dualmanip.methods.dualmanip import DualManipAdapter, DualManipConfig
from dualmanip.methods.interaction import InteractionMethod
from dualmanip.methods.rules import InteractionConfig
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.method import LatencyPolicy, MethodContext
from dualmanip.scene import Catalogue
from dualmanip.semantic.segmentation import Segmenter
from dualmanip.types import FloatArray, Observation


class ReplayError(DualManipError):
    """The replay could not start: no frames, or the semantic path found no plan or no feasible grasp."""


def _r(x: FloatArray | None) -> list[object] | None:
    return None if x is None else np.round(np.asarray(x, float), 6).tolist()


@dataclass(frozen=True)
class ReplayFrame:
    """One observation through the interaction loop's rules: the grasp DualManip transferred to it (TCP
    pose, world; None when a rule decided without adapting: the scene unchanged, the object hardly
    visible), its two contacts and confidence; then what the loop made of it (``outcome``) and the grasp
    the gate would have sent (``T_world_approved``, None when refused)."""

    time_s: float
    T_world_grasp: list[object] | None
    contacts_world_m: list[object] | None
    confidence: float | None
    outcome: str
    T_world_approved: list[object] | None

    @property
    def approved(self) -> bool:
        return self.T_world_approved is not None


@dataclass(frozen=True)
class ReplayResult:
    instruction: str
    plan: list[str]
    planned_at_s: float
    initial_grasp: list[object]
    initial_contacts_m: list[object]
    frames: list[ReplayFrame] = field(default_factory=list)
    plan_check: str = ""  # the plan's grasp re-checked on its own frame: approved, or refused with why

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["approved_frames"] = sum(f.approved for f in self.frames)
        d["transferred_frames"] = sum(f.T_world_grasp is not None for f in self.frames)
        return d


def replay(
    observations: Iterable[Observation],
    *,
    cameras: Iterable[str],
    catalogue: Catalogue,
    instruction: str,
    segmenter: Segmenter,
    backends: Backends = Backends(),
    dualmanip: DualManipConfig = DualManipConfig(),
    interaction: InteractionConfig = InteractionConfig(),
    seed: int = 0,
    grasp_at_s: float | None = None,
    on_frame: Callable[[Observation, ReplayFrame], None] | None = None,
) -> ReplayResult:
    """See the module doc. ``on_frame`` sees each observation and its outcome (a recording)."""
    need = set(cameras)
    it = iter(observations)
    first = next((o for o in it if need <= set(o.frames) and (grasp_at_s is None or o.time_s >= grasp_at_s)), None)
    if first is None:
        raise ReplayError(
            f"the bag has no observation with a frame of every camera ({', '.join(sorted(need))})"
            + (f" at or after {grasp_at_s:g} s" if grasp_at_s is not None else "")
        )
    loop = InteractionMethod(DualManipAdapter(dualmanip), interaction)
    ctx = MethodContext(
        kinematics=ArmKinematics.for_robot(),
        segmenter=segmenter,
        catalogue=catalogue,
        instruction=instruction,
        rates=Rates(),
        latency=LatencyPolicy(mode="measured"),
        seed=seed,
        backends=backends,
    )
    loop.reset(ctx, first)
    try:
        if loop.done:
            raise ReplayError(loop.failure_reason)
        try:
            result = loop.semantic_job(first, loop.checker)()
        except DualManipError as exc:
            raise ReplayError(f"the semantic path failed on the frame at {first.time_s:.2f} s: {exc}") from None
        loop.result = result
        approved, why = loop.jobs.check_plan(result, first)  # the plan's grasp on its own frame
        out = ReplayResult(
            instruction,
            [s.describe() for s in loop.plan.stages],
            first.time_s,
            _r(result.verdict.T_world_grasp) or [],
            _r(result.grasp.contacts_world_m) or [],
            plan_check="approved" if approved is not None else f"refused: {why}",
        )
        adapter = loop.adapter
        assert isinstance(adapter, DualManipAdapter)
        T_pursued = None if approved is None else approved.T_world_grasp
        for obs in it:
            adapter.last_update = None
            payload, outcome, a = loop.jobs.judge(obs, T_pursued)
            sent = payload if isinstance(payload, ApprovedGrasp) else None
            if sent is not None:
                T_pursued = sent.T_world_grasp
            update = adapter.last_update
            f = ReplayFrame(
                obs.time_s,
                _r(a.T_world_grasp) if isinstance(a, Proposal) else None,
                _r(update.contacts_world_m) if update is not None else None,
                round(a.confidence, 4) if isinstance(a, Proposal) else None,
                outcome,
                _r(sent.T_world_grasp) if sent is not None else None,
            )
            out.frames.append(f)
            if on_frame is not None:
                on_frame(obs, f)
        return out
    finally:
        loop.worker.close()
