"""The release pose of a move stage from what the robot sees with the object in its hand.

Method side only: the in-hand transform is estimated from the observed object cloud and the TCP pose
(proprioception); the passive regions were grounded by the semantic path; the stage's constraints are
generated and solved for the release pose with the arm's IK (see :mod:`dualmanip.semantic`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualmanip.robot.kinematics import ArmKinematics, IKConfig
from dualmanip.semantic.anchors import build_anchors, capture_view, estimate_in_hand
from dualmanip.semantic.constraint_generation import EmbeddedConstraintGenerator
from dualmanip.semantic.grounding import Grounding
from dualmanip.semantic.plan import Stage
from dualmanip.semantic.segmentation import prompt_for
from dualmanip.semantic.solver import SolveResult, solve_pose
from dualmanip.sim.tasks.base import ObjectEntry
from dualmanip.types import FloatArray, Observation

MIN_CLEARANCE_M = 0.12


@dataclass(frozen=True)
class ReleasePlan:
    T_world_tcp: FloatArray
    clearance_m: float
    solve: SolveResult


def plan_release(
    obs: Observation,
    segmenter: object,
    stage: Stage,
    passive: tuple[Grounding, ...],
    kin: ArmKinematics,
    entry: ObjectEntry,
    *,
    margin_m: float = 0.05,
) -> ReleasePlan:
    from dualmanip.errors import DualManipError

    assert obs.proprio is not None
    region_prompt = prompt_for(stage.active) if stage.active.region else None
    prompts = [stage.active.name] + ([region_prompt] if region_prompt else [])
    views = [capture_view(obs.frames, obs.proprio.T_world_tcp, segmenter, prompts)]  # type: ignore[arg-type]
    active = estimate_in_hand(
        views,
        stage.active.name,
        T_world_tcp_ref=obs.proprio.T_world_tcp,
        region_prompt=region_prompt,
        region_description=stage.active.description,
        deformable=entry.kind == "deformable",
    )
    anchors = build_anchors(active, passive)
    constraints = EmbeddedConstraintGenerator().generate(stage, anchors)
    # Reachable from here: no random IK restarts (a folded-over posture the servo cannot follow).
    local = ArmKinematics(kin.model, IKConfig(max_restarts=0))
    res = solve_pose(
        constraints,
        active.T_tcp_object,
        T_world_object_ref=active.T_world_object,
        kinematics=local,
        q_seed=obs.proprio.q_rad,
    )
    if not res.ok:
        raise DualManipError(
            f"no feasible release pose (constraints satisfied: {res.satisfied}, reachable: {res.reachable})"
        )
    low = (res.T_world_object @ np.array([*anchors["active.bottom"], 1.0]))[2]
    top = max(g.top_z_m for g in passive) if passive else 0.0
    return ReleasePlan(res.T_world_tcp, max(MIN_CLEARANCE_M, top + margin_m - low), res)
