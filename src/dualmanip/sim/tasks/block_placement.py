"""block-placement — "place a block fish into a bucket".

Task description
    A rigid wooden block fish (body, rounded head, diamond tail; 13 x 4.4 x 3 cm, patterned) lies on the
    table; the robot picks it up and drops it into a bucket (radius 10 cm, 12 cm tall).
Randomisations
    Fish position and heading; bucket position (at least 25 cm from the fish). Single-change: the fish is
    dragged 5-20 cm and turned up to 90 degrees once the gripper comes near. Continuous: the fish keeps
    sliding and turning on a smooth seeded path until grasped.
Success conditions
    The fish's centre is inside the bucket (within its inner radius, below the rim), the fish is at rest,
    and the gripper is not touching it.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.sim.perturbation import perturber_xml
from dualmanip.sim.tasks.base import Layout, SuccessResult, Task, TaskState
from dualmanip.sim.tasks.common import (
    container_xml,
    down_grasp_in_body,
    drop_above,
    in_reach,
    level_grasp,
    nearest_symmetric,
    pos_attr,
    pose_xyz_yaw,
    quat_attr,
    sample_separated,
)
from dualmanip.sim.tasks.registry import register_task
from dualmanip.sim.world import SceneExtras
from dualmanip.types import FloatArray

FISH_HALF = (0.045, 0.022, 0.015)  # body box half sizes (m)
BUCKET_RADIUS_M = 0.10
BUCKET_HEIGHT_M = 0.12


@register_task
class BlockPlacement(Task):
    name = "block-placement"
    instruction = "place a block fish into a bucket"
    category = "general"
    active_object = "block fish"

    def catalogue(self) -> Catalogue:
        hx, hy, hz = FISH_HALF
        return Catalogue(
            (
                ObjectEntry(
                    name="block fish",
                    aliases=("fish", "fish block", "wooden fish", "toy fish", "fish toy", "block"),
                    bodies=("fish",),
                    root_body="fish",
                    kind="rigid",
                    manipulable=True,
                    regions=(
                        Region(
                            "body",
                            "the middle of the fish's body",
                            ("fish",),
                            ((0, 0, 0), (hx, hy + 0.002, hz + 0.002)),
                        ),
                        Region(
                            "head", "the fish's rounded head", ("fish",), ((hx + 0.012, 0, 0), (0.012, hy, hz + 0.002))
                        ),
                        Region(
                            "tail", "the fish's tail fin", ("fish",), ((-hx - 0.02, 0, 0), (0.022, 0.03, hz + 0.002))
                        ),
                    ),
                    description="a rigid patterned wooden block shaped like a fish",
                ),
                ObjectEntry(
                    name="bucket",
                    aliases=("pail", "bin", "container"),
                    bodies=("bucket",),
                    root_body="bucket",
                    kind="fixture",
                    manipulable=False,
                    regions=(Region("opening", "the open top of the bucket", ("bucket",)),),
                    description="a round blue bucket",
                ),
            )
        )

    def sample_layout(self, rng: np.random.Generator, seed: int) -> Layout:
        fish_xy, bucket_xy = sample_separated(rng, 2, 0.27, margin_m=0.04)
        return Layout(
            seed,
            {
                "fish": pose_xyz_yaw(fish_xy[0], fish_xy[1], FISH_HALF[2] + 0.001, rng.uniform(-np.pi, np.pi)),
                "bucket": pose_xyz_yaw(bucket_xy[0], bucket_xy[1], 0.0, 0.0),
            },
        )

    def scene(self, layout: Layout) -> SceneExtras:
        hx, hy, hz = FISH_HALF
        T = layout.poses["fish"]
        pw, pe = perturber_xml("fish")
        fish = f"""
    <body name="fish" pos="{pos_attr(T)}" quat="{quat_attr(T)}">
      <freejoint name="fish_free"/>
      <geom name="fish_body" type="box" size="{hx} {hy} {hz}" material="fish_mat" mass="0.06" friction="1.0 0.01 0.001"/>
      <geom name="fish_head" type="cylinder" pos="{hx} 0 0" size="{hy} {hz}" material="fish_mat" mass="0.01"/>
      <geom name="fish_tail" type="box" pos="{-hx - 0.016} 0 0" euler="0 0 0.785398" size="0.018 0.018 {hz * 0.8:.4g}"
            material="fin_mat" mass="0.01"/>
    </body>"""
        bucket = container_xml(
            "bucket",
            layout.poses["bucket"],
            radius_m=BUCKET_RADIUS_M,
            height_m=BUCKET_HEIGHT_M,
            rgba="0.15 0.35 0.85 1",
        )
        assets = """
    <texture name="fish_tex" type="2d" builtin="checker" rgb1="0.95 0.55 0.1" rgb2="0.98 0.85 0.2" width="64" height="64"
             mark="random" random="0.2" markrgb="0.6 0.2 0.05"/>
    <material name="fish_mat" texture="fish_tex" texrepeat="2 2"/>
    <material name="fin_mat" rgba="0.9 0.3 0.15 1"/>"""
        return SceneExtras(assets=assets, worldbody=fish + bucket + pw, equality=pe)

    def perturbation_valid(self, layout: Layout, new_pos_world_m: FloatArray) -> bool:
        far = np.linalg.norm(new_pos_world_m[:2] - layout.poses["bucket"][:2, 3]) > BUCKET_RADIUS_M + 0.1
        return cast(bool, far and in_reach(new_pos_world_m[:2]))

    def check_success(self, state: TaskState) -> SuccessResult:
        p = state.pos("fish")
        c = state.pos("bucket")
        r = float(np.linalg.norm(p[:2] - c[:2]))
        if r > BUCKET_RADIUS_M - 0.005:
            return SuccessResult(
                False, f"fish is {100 * r:.1f} cm from the bucket's axis (outside the bucket)", "placement off"
            )
        if p[2] > BUCKET_HEIGHT_M:
            return SuccessResult(False, f"fish is above the bucket's rim (z = {100 * p[2]:.1f} cm)", "on the rim")
        if state.speed("fish") > 0.05:
            return SuccessResult(False, "fish is still moving", "still moving")
        if state.in_contact(("fish",), ("finger_left_body", "finger_right_body")):
            return SuccessResult(False, "fish is still in the gripper", "not released")
        return SuccessResult(True, "fish is in the bucket")

    def oracle_grasp(self, state: TaskState) -> FloatArray:
        T_world_fish = state.T_world("fish")
        height = max(0.0, 0.022 - T_world_fish[2, 3])  # keep the pads 3 mm above the table
        T = level_grasp(T_world_fish @ down_grasp_in_body(np.array([0.0, 0.0, height]), np.array([0.0, 1.0, 0.0])))
        return nearest_symmetric(T, state.T_world("gripper"))

    def oracle_place(self, state: TaskState, T_world_tcp: FloatArray, T_tcp_object: FloatArray) -> FloatArray:
        return drop_above(state.pos("bucket") + np.array([0.0, 0.0, BUCKET_HEIGHT_M + 0.05]), T_world_tcp, T_tcp_object)
