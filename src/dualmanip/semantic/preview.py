"""The semantic path on one observation, before any motion: plan → grounding → constraints → solved pose.

:func:`preview_plan` is what ``dualmanip plan`` runs. Before a grasp there is no in-hand transform to
measure, so each manipulation stage is solved for the grasp the interaction module would make: a
top-down grasp at the preceding grasp stage's region (:func:`~dualmanip.semantic.anchors.nominal_grasp`),
the object assumed to keep its observed shape in the hand. Everything here is method side: camera frames,
the segmenter's masks, the robot's own kinematics and the instruction.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.scene import Catalogue
from dualmanip.semantic.anchors import AnchorSet, build_anchors, nominal_grasp, observe_active
from dualmanip.semantic.annotate import annotate
from dualmanip.semantic.constraint_generation import ConstraintGenerator
from dualmanip.semantic.constraints import ConstraintSet
from dualmanip.semantic.grounding import Grounding, GroundingError, ground
from dualmanip.semantic.plan import Plan, Stage
from dualmanip.semantic.planner import Planner
from dualmanip.semantic.segmentation import Segmenter, prompt_for
from dualmanip.semantic.solver import SolveResult, solve_pose
from dualmanip.types import CameraFrame, FloatArray


@dataclass(frozen=True)
class StagePreview:
    stage: Stage
    groundings: tuple[Grounding, ...]  # the active region (when in view) first, then the passive regions
    anchors: AnchorSet | None
    constraints: ConstraintSet | None
    solve: SolveResult | None
    note: str = ""


@dataclass(frozen=True)
class PlanPreview:
    plan: Plan
    stages: tuple[StagePreview, ...]
    image: np.ndarray | None  # the annotated scene (first manipulation stage), (H, W, 3) uint8


def _scene_frame(frames: Mapping[str, CameraFrame]) -> CameraFrame:
    """The frame to annotate: the fixed (scene) camera if there is one, else the first."""
    return frames.get("fixed") or next(iter(frames.values()))


def preview_plan(
    frames: Mapping[str, CameraFrame],
    q_rad: FloatArray,
    instruction: str,
    catalogue: Catalogue,
    *,
    segmenter: Segmenter,
    planner: Planner,
    generator: ConstraintGenerator,
    kinematics: ArmKinematics | None = None,
) -> PlanPreview:
    """Plan ``instruction`` and ground, constrain and solve every manipulation stage on ``frames``."""
    images = [f.rgb for f in frames.values() if f.rgb is not None]
    plan = planner.plan(instruction, catalogue, images)
    scene = _scene_frame(frames)
    out: list[StagePreview] = []
    image = None
    grasp_region: Grounding | None = None
    for stage in plan.stages:
        if stage.action == "grasp":
            grasp_region = ground(frames, segmenter, prompt_for(stage.active), description=stage.active.description)
            out.append(StagePreview(stage, (grasp_region,), None, None, None, "grasped by the interaction module"))
            continue
        passive = tuple(ground(frames, segmenter, prompt_for(r), description=r.description) for r in stage.passive)
        entry = catalogue.get(stage.active.name)
        assert grasp_region is not None  # plan validation: every manipulation follows a grasp
        note = "in-hand transform: nominal top-down grasp at the grasp region (not yet measured)"
        region_prompt = prompt_for(stage.active) if stage.active.region else None
        active = observe_active(
            frames,
            segmenter,
            stage.active.name,
            nominal_grasp(grasp_region),
            held=False,
            region_prompt=region_prompt,
            region_description=stage.active.description,
            deformable=entry.kind == "deformable",
        )
        if region_prompt and active.region is None:
            note += f"; {region_prompt!r} is not in view yet (grounded once held)"
        anchors = build_anchors(active, passive)
        annotated = annotate(scene, anchors)
        constraints = generator.generate(stage, anchors, annotated)
        res = solve_pose(
            constraints,
            active.T_tcp_object,
            T_world_object_ref=active.T_world_object,
            kinematics=kinematics,
            q_seed=q_rad,
        )
        if image is None:
            image = annotate(scene, anchors, T_world_object_solved=res.T_world_object)
        regions = ((active.region,) if active.region is not None else ()) + passive
        out.append(StagePreview(stage, regions, anchors, constraints, res, note))
    return PlanPreview(plan, tuple(out), image)


__all__ = ["GroundingError", "PlanPreview", "StagePreview", "preview_plan"]
