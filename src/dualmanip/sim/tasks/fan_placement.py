"""fan-placement — "place the cooling fan on its mounting location".

Task description
    A 120 mm case fan (120 x 120 x 25 mm, 150 g: dark square frame with corner mounting holes, four
    struts, a hub with a label and seven blades) lies flat on the table beside an open PC chassis. The
    robot grasps it from above across two opposite sides of its frame (120 mm inside the 140 mm stroke,
    pads 3 mm above the table) and sets it flat onto the chassis' fan mount: a seat plate bounded by four
    L-shaped corner posts, 124 mm apart (2 mm clearance each side), 12 mm tall.
Randomisations
    Chassis position (+-5 cm) and heading (+-15 deg); fan position (clear of the chassis, in reach) and
    heading (any). Single-change: the fan is dragged 5-20 cm and turned up to 90 deg once the gripper
    comes near. Continuous: the fan keeps sliding and turning on a smooth seeded path until grasped.
Success conditions
    The fan's centre is within 5 mm of the mount's centre, it lies flat (tilt < 5 deg), its frame is
    square to the mount (yaw within 10 deg, modulo 90 deg), it rests down on the seat (not on a post),
    is at rest, and the gripper is not touching it.
"""

from __future__ import annotations

import numpy as np

from dualmanip.geometry import invert_T, make_T, rotation_angle_rad
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.sim.perturbation import perturber_xml
from dualmanip.sim.tasks.base import Layout, SuccessResult, Task, TaskState
from dualmanip.sim.tasks.common import (
    down_grasp_in_body,
    level_grasp,
    nearest_symmetric,
    pos_attr,
    pose_xyz_yaw,
    quat_attr,
    yaw_matrix,
)
from dualmanip.sim.tasks.pc_chassis import (
    FAN_MOUNT_BODY,
    FAN_SIZE_M,
    GRIPPER_BODIES,
    chassis_assets,
    chassis_entry,
    chassis_xml,
    placeable_xy,
    sample_chassis_pose,
    sample_clear_xy,
)
from dualmanip.sim.tasks.registry import register_task
from dualmanip.sim.world import SceneExtras
from dualmanip.types import FloatArray

# Fan frame: origin at the fan's centre (mid-thickness), z along its axis, x and y across its sides.
FAN_HALF_H_M = 0.0125
BAR_M = 0.012  # frame side bar width
FAN_RADIUS_M = FAN_SIZE_M / np.sqrt(2.0)
PAD_ABOVE_BOTTOM_M = 0.003  # pad lower edge above the fan's underside (the pads are 38 mm long)
PAD_HALF_LEN_M = 0.019
MAX_OFFSET_M = 0.005
MAX_TILT_RAD = np.deg2rad(5.0)
MAX_YAW_RAD = np.deg2rad(10.0)


@register_task
class FanPlacement(Task):
    name = "fan-placement"
    instruction = "place the cooling fan on its mounting location"
    category = "assembly"
    active_object = "cooling fan"

    def catalogue(self) -> Catalogue:
        return Catalogue(
            (
                ObjectEntry(
                    name="cooling fan",
                    aliases=("fan", "case fan", "120 mm fan", "computer fan", "cooler fan", "pc fan"),
                    bodies=("fan", "fan_rotor"),
                    root_body="fan",
                    kind="rigid",
                    manipulable=True,
                    regions=(
                        Region("frame", "the square outer frame (grasp its sides)", ("fan",)),
                        Region(
                            "hub", "the central hub with its label", ("fan_rotor",), ((0, 0, 0), (0.021, 0.021, 0.013))
                        ),
                        Region("blades", "the fan blades", ("fan_rotor",)),
                    ),
                    description="a black 120 mm PC case fan",
                ),
                chassis_entry(),
                ObjectEntry(
                    name="fan mount",
                    aliases=(
                        "mount",
                        "fan seat",
                        "fan bracket",
                        "mounting location",
                        "fan mounting location",
                        "fan mount",
                    ),
                    bodies=(FAN_MOUNT_BODY,),
                    root_body=FAN_MOUNT_BODY,
                    kind="fixture",
                    manipulable=False,
                    regions=(Region("seat", "the square seat between the corner posts", (FAN_MOUNT_BODY,)),),
                    description="the square 120 mm fan seat in the chassis",
                ),
            )
        )

    def sample_layout(self, rng: np.random.Generator, seed: int) -> Layout:
        T_chassis = sample_chassis_pose(rng)
        xy = sample_clear_xy(rng, T_chassis, FAN_RADIUS_M)
        T_fan = pose_xyz_yaw(xy[0], xy[1], FAN_HALF_H_M + 0.0005, rng.uniform(-np.pi, np.pi))
        return Layout(seed, {"pc_chassis": T_chassis, "fan": T_fan})

    def scene(self, layout: Layout) -> SceneExtras:
        T = layout.poses["fan"]
        h, s, b = FAN_HALF_H_M, FAN_SIZE_M / 2, BAR_M / 2
        frame = 'material="fan_frame_mat" mass="0.025"'
        deco = 'contype="0" conaffinity="0" mass="0.0001"'
        bars = (
            f'<geom name="fan_bar_xp" type="box" pos="{s - b} 0 0" size="{b} {s} {h}" {frame}/>'
            f'<geom name="fan_bar_xn" type="box" pos="{-s + b} 0 0" size="{b} {s} {h}" {frame}/>'
            f'<geom name="fan_bar_yp" type="box" pos="0 {s - b} 0" size="{s - 2 * b} {b} {h}" {frame}/>'
            f'<geom name="fan_bar_yn" type="box" pos="0 {-s + b} 0" size="{s - 2 * b} {b} {h}" {frame}/>'
        )
        holes = "".join(
            f'<geom name="fan_hole{i}" type="cylinder" pos="{sx * 0.0525} {sy * 0.0525} 0" '
            f'size="0.0025 {h + 1e-4:.5g}" material="fan_hole_mat" {deco}/>'
            for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1)))
        )
        struts = "".join(
            f'<geom name="fan_strut{k}" type="box" pos="{0.034 * np.cos(a):.5g} {0.034 * np.sin(a):.5g} {-h + 0.0015}" '
            f'euler="0 0 {a:.5f}" size="0.0145 0.0015 0.0015" material="fan_frame_mat" mass="0.001"/>'
            for k, a in enumerate(np.arange(4) * np.pi / 2)
        )
        blades = "".join(
            f'<geom name="fan_blade{k}" type="box" pos="{0.034 * np.cos(a):.5g} {0.034 * np.sin(a):.5g} 0" '
            f'quat="{quat_attr(make_T(yaw_matrix(a) @ _roll(0.45), np.zeros(3)))}" size="0.0135 0.009 0.001" '
            f'material="fan_blade_mat" mass="0.002"/>'
            for k, a in enumerate(np.arange(7) * 2 * np.pi / 7)
        )
        fan = f"""
    <body name="fan" pos="{pos_attr(T)}" quat="{quat_attr(T)}">
      <freejoint name="fan_free"/>
      {bars}{holes}{struts}
      <body name="fan_rotor">
        <geom name="fan_hub" type="cylinder" size="0.02 {h - 0.001:.5g}" material="fan_frame_mat" mass="0.03"/>
        <geom name="fan_label" type="cylinder" pos="0 0 {h - 0.001:.5g}" size="0.017 0.0002" material="fan_label_mat"
              {deco}/>
        {blades}
      </body>
    </body>"""
        assets = (
            chassis_assets()
            + """
    <texture name="fan_frame_tex" type="2d" builtin="flat" rgb1="0.12 0.12 0.13" width="64" height="64"
             mark="random" random="0.12" markrgb="0.45 0.45 0.5"/>
    <material name="fan_frame_mat" texture="fan_frame_tex" texrepeat="3 3"/>
    <material name="fan_hole_mat" rgba="0.02 0.02 0.02 1"/>
    <material name="fan_blade_mat" rgba="0.3 0.3 0.33 1"/>
    <texture name="fan_label_tex" type="2d" builtin="checker" rgb1="0.95 0.8 0.1" rgb2="0.1 0.1 0.1" width="32"
             height="32"/>
    <material name="fan_label_mat" texture="fan_label_tex" texrepeat="3 3"/>"""
        )
        pw, pe = perturber_xml("fan")
        return SceneExtras(assets=assets, worldbody=chassis_xml(layout.poses["pc_chassis"]) + fan + pw, equality=pe)

    def perturbation_valid(self, layout: Layout, new_pos_world_m: FloatArray) -> bool:
        return placeable_xy(layout.poses["pc_chassis"], new_pos_world_m[:2], FAN_RADIUS_M)

    def check_success(self, state: TaskState) -> SuccessResult:
        T = invert_T(state.T_world(FAN_MOUNT_BODY)) @ state.T_world("fan")
        off = float(np.linalg.norm(T[:2, 3]))
        if off > MAX_OFFSET_M:
            return SuccessResult(
                False, f"fan is {1000 * off:.1f} mm from the fan mount's centre (max 5 mm)", "placement off"
            )
        tilt = float(np.arccos(np.clip(abs(T[2, 2]), -1.0, 1.0)))  # either face up
        if tilt > MAX_TILT_RAD:
            return SuccessResult(False, f"fan is tilted {np.rad2deg(tilt):.1f} deg (not flat on the mount)", "tilted")
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        yaw_off = abs((yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)
        if yaw_off > MAX_YAW_RAD:
            return SuccessResult(
                False, f"fan is turned {np.rad2deg(yaw_off):.1f} deg from the mount's square (max 10)", "placement off"
            )
        lift = T[2, 3] - FAN_HALF_H_M
        if lift > 0.003:
            return SuccessResult(
                False, f"fan is {1000 * lift:.1f} mm above the mount's seat (not down on it)", "seated short"
            )
        if state.speed("fan") > 0.05:
            return SuccessResult(False, "fan is still moving", "still moving")
        if state.in_contact(("fan", "fan_rotor"), GRIPPER_BODIES):
            return SuccessResult(False, "fan is still in the gripper", "not released")
        return SuccessResult(True, f"fan sits on its mount ({1000 * off:.1f} mm off centre)")

    def oracle_grasp(self, state: TaskState) -> FloatArray:
        T_fan = state.T_world("fan")
        z = T_fan[2, 3] - FAN_HALF_H_M + PAD_ABOVE_BOTTOM_M + PAD_HALF_LEN_M
        T_ref = state.T_world("gripper")
        cands = []
        for axis in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):  # across either pair of sides
            T = level_grasp(T_fan @ down_grasp_in_body(np.zeros(3), axis))
            T[:3, 3] = [T_fan[0, 3], T_fan[1, 3], z]
            cands.append(nearest_symmetric(T, T_ref))
        return min(cands, key=lambda T: rotation_angle_rad(T[:3, :3], T_ref[:3, :3]))

    def oracle_place(self, state: TaskState, T_world_tcp: FloatArray, T_tcp_object: FloatArray) -> FloatArray:
        # The fan is square: of its four headings on the mount take the one needing the least wrist turn.
        T_mount = state.T_world(FAN_MOUNT_BODY)
        cands = [
            T_mount
            @ make_T(yaw_matrix(k * np.pi / 2), np.array([0.0, 0.0, FAN_HALF_H_M + 0.0015]))
            @ invert_T(T_tcp_object)
            for k in range(4)
        ]
        return min(cands, key=lambda T: rotation_angle_rad(T[:3, :3], T_world_tcp[:3, :3]))


def _roll(angle_rad: float) -> FloatArray:
    """Rotation about x: pitches a blade about its radial axis."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
