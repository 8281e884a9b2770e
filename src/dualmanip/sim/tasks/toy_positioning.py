"""toy-positioning — "position an Ultraman toy between the monster and astronaut figurines".

Task description
    A posable Ultraman action figure (22 cm tall, 0.21 kg; silver and red, chequered suit) stands on the
    table. Its head turns (yaw) and its arms and legs swing (shoulder and hip pitch; ankles keep the soles
    flat) on stiff joints that hold a pose like a real toy's (hidden position servos ``toy_*_a``, which the
    perturber also drives). The robot picks it up and stands it between a green monster (kaiju, 15.6 cm)
    and a white astronaut (13.4 cm) figurine, which are fixed to the table.
Randomisations
    Figurine pair: midpoint, heading and spacing (25-40 cm); both face the same way, across the pair's
    line. Toy position and heading, away from the figurines and off to one side of their line (so that
    carrying it to the midpoint never sweeps it over a figurine). Limbs start at the rest pose.
    Single-change: once the gripper comes near, the toy is lifted 6 mm, carried 5-20 cm and turned up to
    90 degrees (held upright by the perturber's weld on the torso), re-posed (head and arms to new angles
    within +-0.9 rad, legs to a stride within +-0.35 rad) and set down. Continuous: the toy keeps moving
    and turning on a smooth seeded path, head and arms waving and legs striding, until it is grasped.
    Every displacement keeps it in reach, 17 cm from both figurines and off to one side of their line.
Success conditions
    The torso is upright (its z axis within 25 degrees of vertical), the torso centre projects onto the
    monster-astronaut segment at 0.2 < t < 0.8 and lies within 6 cm of it, the toy is at rest and the
    gripper is not touching it.

Frames: the toy's root body ``toy`` is the torso (origin at its centre; x forward out of the chest, y to
its left, z up the spine). Figurine frames sit on the table under their centres, x facing forward.
"""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np

from dualmanip.geometry import invert_T, make_T
from dualmanip.robot.mjcf import ARM_JOINTS
from dualmanip.robot.spec import IIWA14
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.sim.perturbation import PERTURBER_BODY, PERTURBER_WELD, PerturbationPlan, perturber_xml
from dualmanip.sim.tasks.base import Layout, Setting, SuccessResult, Task, TaskState
from dualmanip.sim.tasks.common import (
    REACH_X_M,
    REACH_Y_M,
    LayoutError,
    down_grasp_in_body,
    in_reach,
    level_grasp,
    nearest_symmetric,
    pos_attr,
    pose_xyz_yaw,
    quat_attr,
)
from dualmanip.sim.tasks.registry import register_task
from dualmanip.sim.world import SceneExtras
from dualmanip.types import FloatArray

TORSO_HALF = (0.017, 0.026, 0.032)  # chest depth, shoulder width, height half sizes (m)
STAND_Z_M = 0.140  # torso centre above the table with the limbs at rest (hip 4.8 cm below, sole 9.2 cm below that)
TOY_BODIES = ("toy", "toy_head", "toy_arm_l", "toy_arm_r", "toy_leg_l", "toy_leg_r", "toy_foot_l", "toy_foot_r")
# Hidden servos that hold (and, for the perturber, re-pose) the limbs: actuator → (joint, range rad).
TOY_SERVOS = {
    "toy_head_a": ("toy_head", 1.5),
    "toy_shoulder_l_a": ("toy_shoulder_l", 2.5),
    "toy_shoulder_r_a": ("toy_shoulder_r", 2.5),
    "toy_hip_l_a": ("toy_hip_l", 1.0),
    "toy_hip_r_a": ("toy_hip_r", 1.0),
    "toy_ankle_l_a": ("toy_ankle_l", 1.0),
    "toy_ankle_r_a": ("toy_ankle_r", 1.0),
}
SWING_SERVOS = ("toy_head_a", "toy_shoulder_l_a", "toy_shoulder_r_a", "toy_hip_l_a")  # drawn; the rest follow
SWING_RANGE_RAD = 0.9  # head / arm re-posing
STRIDE_RANGE_RAD = 0.35  # legs: a stride (left forward, right back) so the toy still stands on its feet
SPACING_M = (0.25, 0.40)
TOY_CLEARANCE_M = 0.17  # toy centre to figurine centre: open fingers (7 cm + finger) clear the figurine
CORRIDOR_COS = np.cos(np.deg2rad(45.0))  # the toy sits within 45 degrees of the pair's normal, seen from the midpoint
CORRIDOR_MIN_M = 0.15
BETWEEN_T = (0.2, 0.8)
BETWEEN_LATERAL_M = 0.06
UPRIGHT_DEG = 25.0
RELEASE_GAP_M = 0.01  # soles this far above the table at release
SERVO_KP = 5.0  # N m / rad: stiff, so a limb knocked or loaded while carried barely gives
WELD_TIMECONST_S = 0.01
PERTURBER_LIFT_M = 0.006
WRIST_LIMIT_RAD = IIWA14.q_limits_rad[-1]
FINGERS = ("finger_left_body", "finger_right_body")


def _toy_xml(T: FloatArray) -> str:
    hx, hy, hz = TORSO_HALF
    ghost = 'contype="0" conaffinity="0"'  # painted details: seen, never touched
    eyes = "".join(
        f'<geom type="ellipsoid" pos="0.011 {y} 0.024" size="0.004 0.005 0.003" rgba="1 0.9 0.3 1" {ghost}/>'
        for y in (0.007, -0.007)
    )

    def arm(side: str, s: int) -> str:
        return f"""
      <body name="toy_arm_{side}" pos="0 {s * 0.036} 0.024">
        <joint name="toy_shoulder_{side}" class="toy_joint" axis="0 1 0" range="-2.5 2.5"/>
        <geom type="sphere" size="0.010" material="toy_red" mass="0.004"/>
        <geom type="capsule" fromto="0 0 -0.004 0 0 -0.056" size="0.0085" material="toy_suit" mass="0.010"/>
        <geom type="sphere" pos="0 0 -0.064" size="0.0095" material="toy_silver" mass="0.004"/>
      </body>"""

    def leg(side: str, s: int) -> str:
        # The ankle keeps the sole parallel to the pelvis when the perturber re-poses the hip (it drives
        # ankle = -hip): a stride then stands on two flat feet instead of on a heel and a toe.
        return f"""
      <body name="toy_leg_{side}" pos="0 {s * 0.013} -0.048">
        <joint name="toy_hip_{side}" class="toy_joint" axis="0 1 0" range="-1.0 1.0"/>
        <geom type="capsule" fromto="0 0 -0.004 0 0 -0.072" size="0.0105" material="toy_suit" mass="0.018"/>
        <body name="toy_foot_{side}" pos="0 0 -0.078">
          <joint name="toy_ankle_{side}" class="toy_joint" axis="0 1 0" range="-1.0 1.0"/>
          <geom type="box" pos="0.004 0 -0.008" size="0.024 0.011 0.006" material="toy_red" mass="0.012"
                friction="0.5 0.005 0.0005" priority="1"/>
        </body>
      </body>"""

    return f"""
    <body name="toy" pos="{pos_attr(T)}" quat="{quat_attr(T)}">
      <freejoint name="toy_free"/>
      <geom name="toy_torso" type="box" size="{hx} {hy} {hz}" material="toy_suit" mass="0.070"/>
      <geom name="toy_belt" type="box" pos="0 0 -0.042" size="0.015 0.022 0.010" material="toy_red" mass="0.020"/>
      <geom name="toy_timer" type="cylinder" pos="{hx} 0 0.012" euler="0 1.5708 0" size="0.006 0.0015"
            rgba="0.2 0.6 1 1" mass="0.001" {ghost}/>
      <body name="toy_head" pos="0 0 {hz + 0.002}">
        <joint name="toy_head" class="toy_joint" axis="0 0 1" range="-1.5 1.5"/>
        <geom name="toy_face" type="ellipsoid" pos="0 0 0.021" size="0.015 0.016 0.021" mass="0.024"
              material="toy_silver"/>
        <geom name="toy_crest" type="box" pos="0 0 0.040" size="0.013 0.002 0.005" material="toy_silver" mass="0.002"/>
        {eyes}
      </body>{arm("l", 1)}{arm("r", -1)}{leg("l", 1)}{leg("r", -1)}
    </body>"""


def _monster_xml(T: FloatArray) -> str:
    legs = "".join(
        f'<geom type="cylinder" pos="-0.005 {s * 0.022} 0.02" size="0.014 0.02" rgba="0.1 0.35 0.12 1"/>'
        f'<geom type="capsule" fromto="0.02 {s * 0.03} 0.085 0.042 {s * 0.032} 0.065" size="0.007" '
        'material="monster_mat"/>'
        f'<geom type="sphere" pos="0.03 {s * 0.011} 0.125" size="0.004" rgba="1 0.85 0.1 1"/>'
        for s in (1, -1)
    )
    spikes = "".join(
        f'<geom type="ellipsoid" pos="{-0.031 + 0.004 * k} 0 {0.05 + 0.026 * k}" size="0.006 0.003 0.011" '
        f'rgba="0.08 0.25 0.1 1"/>'
        for k in range(3)
    )
    return f"""
    <body name="monster" pos="{pos_attr(T)}" quat="{quat_attr(T)}">
      <geom name="monster_body" type="ellipsoid" pos="0 0 0.065" size="0.032 0.036 0.045" material="monster_mat"/>
      <geom type="ellipsoid" pos="0.016 0 0.06" size="0.018 0.026 0.034" rgba="0.75 0.8 0.45 1"/>
      <geom name="monster_head" type="ellipsoid" pos="0.012 0 0.118" size="0.024 0.022 0.022" material="monster_mat"/>
      <geom type="ellipsoid" pos="0.034 0 0.112" size="0.014 0.014 0.011" material="monster_mat"/>
      <geom type="capsule" fromto="0.02 0 0.135 0.03 0 0.152" size="0.004" rgba="0.95 0.92 0.8 1"/>
      <geom name="monster_tail" type="capsule" fromto="-0.025 0 0.045 -0.075 0 0.012" size="0.013"
            material="monster_mat"/>{legs}{spikes}
    </body>"""


def _astronaut_xml(T: FloatArray) -> str:
    limbs = "".join(
        f'<geom type="box" pos="0.005 {s * 0.015} 0.006" size="0.016 0.011 0.006" rgba="0.45 0.45 0.5 1"/>'
        f'<geom type="capsule" fromto="0 {s * 0.015} 0.014 0 {s * 0.015} 0.045" size="0.011" material="astro_mat"/>'
        f'<geom type="capsule" fromto="0 {s * 0.034} 0.088 0.004 {s * 0.036} 0.05" size="0.009" material="astro_mat"/>'
        for s in (1, -1)
    )
    return f"""
    <body name="astronaut" pos="{pos_attr(T)}" quat="{quat_attr(T)}">
      <geom name="astronaut_torso" type="box" pos="0 0 0.068" size="0.016 0.026 0.026" material="astro_mat"/>
      <geom type="box" pos="-0.026 0 0.072" size="0.01 0.022 0.024" rgba="0.75 0.75 0.78 1"/>
      <geom type="box" pos="0.017 0 0.07" size="0.002 0.012 0.008" rgba="0.2 0.3 0.8 1"/>
      <geom name="astronaut_helmet" type="sphere" pos="0 0 0.112" size="0.022" material="astro_mat"/>
      <geom type="ellipsoid" pos="0.012 0 0.113" size="0.013 0.016 0.012" rgba="0.85 0.65 0.2 1"/>{limbs}
    </body>"""


ASSETS = """
    <texture name="toy_tex" type="2d" builtin="checker" rgb1="0.82 0.82 0.86" rgb2="0.8 0.08 0.08" width="64"
             height="64" mark="random" random="0.15" markrgb="0.3 0.3 0.35"/>
    <material name="toy_suit" texture="toy_tex" texrepeat="3 3" specular="0.5"/>
    <texture name="toy_silver_tex" type="2d" builtin="flat" rgb1="0.8 0.8 0.84" width="64" height="64"
             mark="random" random="0.1" markrgb="0.8 0.1 0.1"/>
    <material name="toy_silver" texture="toy_silver_tex" specular="0.6"/>
    <material name="toy_red" rgba="0.8 0.08 0.08 1"/>
    <texture name="monster_tex" type="2d" builtin="checker" rgb1="0.2 0.6 0.2" rgb2="0.15 0.45 0.15" width="64"
             height="64" mark="random" random="0.2" markrgb="0.05 0.2 0.05"/>
    <material name="monster_mat" texture="monster_tex" texrepeat="3 3"/>
    <texture name="astro_tex" type="2d" builtin="flat" rgb1="0.95 0.95 0.95" width="64" height="64" mark="random"
             random="0.1" markrgb="0.6 0.6 0.65"/>
    <material name="astro_mat" texture="astro_tex"/>"""
# Stiff, damped joints with a little dry friction: a posable toy's limbs stay where they are put.
DEFAULTS = """
    <default class="toy_joint">
      <joint type="hinge" damping="0.06" frictionloss="0.02" armature="0.0002"/>
    </default>"""


def _figurine(name: str, aliases: tuple[str, ...], what: str) -> ObjectEntry:
    region = Region("figurine", f"the whole {name} figurine", (name,))
    return ObjectEntry(
        name=name,
        aliases=aliases,
        bodies=(name,),
        root_body=name,
        kind="fixture",
        manipulable=False,
        regions=(region,),
        description=f"{what} figurine fixed to the table",
    )


def _segment_coords(p_xy: FloatArray, a_xy: FloatArray, b_xy: FloatArray) -> tuple[float, float]:
    """(t along a→b, 0 at a and 1 at b; distance (m) from the segment's line) of a point."""
    d = b_xy - a_xy
    t = float((p_xy - a_xy) @ d / (d @ d))
    lateral = float(abs(d[0] * (p_xy[1] - a_xy[1]) - d[1] * (p_xy[0] - a_xy[0])) / np.linalg.norm(d))
    return t, lateral


def _support_z(gtype: int, size: FloatArray, R_world_geom: FloatArray) -> float:
    """Half height of a primitive geom along world z (its centre minus this is its lowest point)."""
    u = np.abs(R_world_geom[2, :])  # world z in the geom's frame
    if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        return float(size[0])
    if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return float(size[0] + size[1] * u[2])
    if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return float(size[0] * np.hypot(u[0], u[1]) + size[1] * u[2])
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        return float(u @ size[:3])
    return float(np.linalg.norm(u * size[:3]))  # ellipsoid


@register_task
class ToyPositioning(Task):
    name = "toy-positioning"
    instruction = "position an Ultraman toy between the monster and astronaut figurines"
    category = "general"
    active_object = "ultraman toy"

    def catalogue(self) -> Catalogue:
        hx, hy, hz = TORSO_HALF
        toy = ObjectEntry(
            name="ultraman toy",
            aliases=("ultraman", "toy", "action figure", "hero figure", "ultraman figure", "figure", "posable toy"),
            bodies=TOY_BODIES,
            root_body="toy",
            kind="articulated",
            manipulable=True,
            regions=(
                Region("torso", "the toy's chest and back", ("toy",), ((0, 0, 0), (hx + 0.002, hy + 0.002, hz))),
                Region("head", "the toy's silver head with its crest", ("toy_head",)),
                Region("arms", "the toy's two arms", ("toy_arm_l", "toy_arm_r")),
                Region("legs", "the toy's two legs and feet", ("toy_leg_l", "toy_leg_r", "toy_foot_l", "toy_foot_r")),
            ),
            description="a posable silver-and-red Ultraman action figure standing on its feet",
        )
        monster = _figurine("monster", ("monster figurine", "kaiju", "green monster", "monster toy"), "a green kaiju")
        astronaut = _figurine("astronaut", ("astronaut figurine", "spaceman", "white astronaut"), "a white astronaut")
        return Catalogue((toy, monster, astronaut))

    # -- layout and its validity ------------------------------------------------------------------------
    @staticmethod
    def _spot_ok(a: FloatArray, b: FloatArray, xy: FloatArray) -> bool:
        """Whether the toy may stand at ``xy``: in reach, clear of the figurines at ``a`` and ``b``, and off
        to one side of them (so carrying it to their midpoint never passes over one)."""
        if not in_reach(xy, 0.04) or min(np.linalg.norm(xy - a), np.linalg.norm(xy - b)) < TOY_CLEARANCE_M:
            return False
        v, u = xy - (a + b) / 2, (b - a) / np.linalg.norm(b - a)
        r = float(np.linalg.norm(v))
        return r >= CORRIDOR_MIN_M and abs(v @ u) <= CORRIDOR_COS * r

    def sample_layout(self, rng: np.random.Generator, seed: int) -> Layout:
        for _ in range(2000):
            mid = rng.uniform([REACH_X_M[0] + 0.08, REACH_Y_M[0] + 0.08], [REACH_X_M[1] - 0.08, REACH_Y_M[1] - 0.08])
            heading, spacing = rng.uniform(-np.pi, np.pi), rng.uniform(*SPACING_M)
            u = np.array([np.cos(heading), np.sin(heading)])
            a, b = mid - spacing / 2 * u, mid + spacing / 2 * u
            toy_xy = rng.uniform([REACH_X_M[0], REACH_Y_M[0]], [REACH_X_M[1], REACH_Y_M[1]])
            # Room around the toy (every spot 6 cm away valid too), so the perturber has somewhere to take it.
            ring = [toy_xy + 0.06 * np.array([np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)]) for k in range(8)]
            if in_reach(a, 0.02) and in_reach(b, 0.02) and all(self._spot_ok(a, b, p) for p in [toy_xy, *ring]):
                # The figurines face the same way, across their line (towards either side), a little jittered.
                facing = heading + rng.choice([-1.0, 1.0]) * np.pi / 2
                return Layout(
                    seed,
                    {
                        "toy": pose_xyz_yaw(toy_xy[0], toy_xy[1], STAND_Z_M + 0.001, rng.uniform(-np.pi, np.pi)),
                        "monster": pose_xyz_yaw(a[0], a[1], 0.0, facing + rng.uniform(-0.3, 0.3)),
                        "astronaut": pose_xyz_yaw(b[0], b[1], 0.0, facing + rng.uniform(-0.3, 0.3)),
                    },
                    {"spacing_m": float(spacing)},
                )
        raise LayoutError(f"{self.name}: no valid layout for seed {seed}")

    def scene(self, layout: Layout) -> SceneExtras:
        pw, _ = perturber_xml("toy")
        # The shared weld, changed in two ways for a tall, light toy on two feet: it lifts the toy a few mm
        # as it grabs (a hand picking the figure up to move it; dragged on its soles, the feet's friction
        # wedges a leg against the table and tips it), and it is stiffer (10 ms, not 30 ms) so the toy's
        # weight sags it well under that lift. The perturber finds it by the shared names.
        pe = (
            f'<weld name="{PERTURBER_WELD}" body1="{PERTURBER_BODY}" body2="toy" active="false" '
            f'relpose="0 0 {PERTURBER_LIFT_M} 1 0 0 0" solref="{WELD_TIMECONST_S} 1" solimp="0.9 0.95 0.001"/>'
        )
        servos = "".join(
            f'<position name="{a}" joint="{j}" kp="{SERVO_KP}" ctrlrange="{-r} {r}" forcerange="-1 1"/>'
            for a, (j, r) in TOY_SERVOS.items()
        )
        world = _toy_xml(layout.poses["toy"]) + _monster_xml(layout.poses["monster"])
        return SceneExtras(
            assets=ASSETS,
            defaults=DEFAULTS,
            worldbody=world + _astronaut_xml(layout.poses["astronaut"]) + pw,
            actuators=servos,
            equality=pe,
        )

    # -- perturbation: displacement + turn + re-posing ----------------------------------------------------
    def perturbation(self, setting: Setting, rng: np.random.Generator, layout: Layout) -> PerturbationPlan:
        start = layout.poses["toy"][:3, 3]
        for attempt in range(300):
            plan = PerturbationPlan.sample(
                setting,
                "toy",
                rng,
                joints=SWING_SERVOS,
                joint_range_rad=SWING_RANGE_RAD,
                # Gentler paths after many misses: a cramped layout still gets a valid continuous motion.
                continuous_amplitude_m=((0.03, 0.06), (0.015, 0.03), (0.01, 0.015))[attempt // 100],
            )
            plan = self._as_stride(plan)
            if all(self.perturbation_valid(layout, start + np.array([*d, 0.0])) for d in _path_offsets(plan)):
                return plan
        raise LayoutError(f"{self.name}: no valid perturbation for seed {layout.seed}")

    @staticmethod
    def _as_stride(plan: PerturbationPlan) -> PerturbationPlan:
        """Legs move in opposition and less than the arms (a stride), ankles keep the soles flat."""

        def stride(q: dict[str, float]) -> dict[str, float]:
            if "toy_hip_l_a" not in q:
                return q
            hip = q["toy_hip_l_a"] * STRIDE_RANGE_RAD / SWING_RANGE_RAD
            legs = {"toy_hip_l_a": hip, "toy_hip_r_a": -hip, "toy_ankle_l_a": -hip, "toy_ankle_r_a": hip}
            return {**q, **legs}

        return replace(plan, joint_targets=stride(plan.joint_targets), joint_amplitudes=stride(plan.joint_amplitudes))

    def perturbation_valid(self, layout: Layout, new_pos_world_m: FloatArray) -> bool:
        a, b = layout.poses["monster"][:2, 3], layout.poses["astronaut"][:2, 3]
        return self._spot_ok(a, b, np.asarray(new_pos_world_m)[:2])

    # -- referee ----------------------------------------------------------------------------------------
    def check_success(self, state: TaskState) -> SuccessResult:
        T = state.T_world("toy")
        tilt_deg = float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))
        if tilt_deg > UPRIGHT_DEG:
            return SuccessResult(
                False, f"toy is not upright (torso tilted {tilt_deg:.0f} degrees from vertical)", "tilted"
            )
        t, lateral = _segment_coords(T[:2, 3], state.pos("monster")[:2], state.pos("astronaut")[:2])
        if not BETWEEN_T[0] < t < BETWEEN_T[1] or lateral > BETWEEN_LATERAL_M:
            return SuccessResult(
                False,
                f"toy is not between the figurines (t = {t:.2f} along monster→astronaut, "
                f"{100 * lateral:.1f} cm off their line)",
                "placement off",
            )
        if state.speed("toy") > 0.05:
            return SuccessResult(False, "toy is still moving", "still moving")
        if state.in_contact(TOY_BODIES, FINGERS):
            return SuccessResult(False, "toy is still in the gripper", "not released")
        return SuccessResult(True, "toy stands between the monster and the astronaut")

    # -- oracle -----------------------------------------------------------------------------------------
    def oracle_grasp(self, state: TaskState) -> FloatArray:
        # Top-down on the torso, pads on chest and back: the fingers pass in front of and behind the head
        # (narrower than the chest) and between the arms and the torso's sides never come near the pads.
        T = level_grasp(state.T_world("toy") @ down_grasp_in_body(np.zeros(3), np.array([1.0, 0.0, 0.0])))
        return nearest_symmetric(T, state.T_world("gripper"))

    def oracle_place(self, state: TaskState, T_world_tcp: FloatArray, T_tcp_object: FloatArray) -> FloatArray:
        # Stand the toy upright at the midpoint facing across the pair's line (the opening fingers then
        # move away from the figurines). Of the two facings take the one nearer its heading in hand, unless
        # reaching it would drive the last wrist joint into its limit (the arm's swing turns the wrist too).
        a, b = state.pos("monster")[:2], state.pos("astronaut")[:2]
        u = (b - a) / np.linalg.norm(b - a)
        n = np.array([-u[1], u[0]])
        if n @ (T_world_tcp @ T_tcp_object)[:2, 0] < 0:
            n = -n
        poses = []
        for facing in (n, -n):
            R = np.array([[facing[0], -facing[1], 0.0], [facing[1], facing[0], 0.0], [0.0, 0.0, 1.0]])
            z = self._depth_below_root(state, R) + RELEASE_GAP_M
            poses.append(make_T(R, np.array([*(a + b) / 2, z])) @ invert_T(T_tcp_object))
        j7 = [_predicted_wrist_rad(state, T_world_tcp, T) for T in poses]
        if abs(j7[0]) > WRIST_LIMIT_RAD - 0.4 and abs(j7[1]) < abs(j7[0]):
            return poses[1]
        return poses[0]

    @staticmethod
    def _depth_below_root(state: TaskState, R_world_root: FloatArray) -> float:
        """How far (m) the toy's lowest point would be below its torso centre with the torso at
        ``R_world_root`` and the limbs as they are now (a stride stands lower than the rest pose)."""
        m, d = state.model, state.data
        T_root_world = invert_T(state.T_world("toy"))
        ids = [state.body_id(b) for b in TOY_BODIES]
        depth = 0.0
        for g in np.flatnonzero(np.isin(m.geom_bodyid, ids) & (m.geom_contype > 0)):
            T_root_geom = T_root_world @ make_T(d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g])
            R = R_world_root @ T_root_geom[:3, :3]
            low = (R_world_root @ T_root_geom[:3, 3])[2] - _support_z(int(m.geom_type[g]), m.geom_size[g], R)
            depth = max(depth, -float(low))
        return depth


def _wrap(angle_rad: float) -> float:
    return float((angle_rad + np.pi) % (2 * np.pi) - np.pi)


def _predicted_wrist_rad(state: TaskState, T_world_tcp: FloatArray, T_world_target: FloatArray) -> float:
    """Where the iiwa's J7 ends up (rad) if the TCP moves to the target the short way round. With the TCP
    pointing down its heading is about (base azimuth - J7 + const): a swing of J1 must be undone at J7."""
    heading = _wrap(
        np.arctan2(T_world_target[1, 0], T_world_target[0, 0]) - np.arctan2(T_world_tcp[1, 0], T_world_tcp[0, 0])
    )
    azimuth = _wrap(
        np.arctan2(T_world_target[1, 3], T_world_target[0, 3]) - np.arctan2(T_world_tcp[1, 3], T_world_tcp[0, 3])
    )
    return float(state.data.joint(ARM_JOINTS[-1]).qpos[0]) + azimuth - heading


def _path_offsets(plan: PerturbationPlan, horizon_s: float = 45.0) -> FloatArray:
    """(N, 2) xy displacements (m) the perturber may impose: single-change its whole drag, continuous its path."""
    if plan.setting == "static":
        return np.zeros((1, 2))
    if plan.setting == "single-change":
        return np.linspace(0.0, 1.0, 11)[:, None] * np.asarray(plan.displacement_m)
    tau = np.arange(0.0, horizon_s, 0.1)[:, None]
    a, p, ph = (np.asarray(v) for v in (plan.amplitudes_m, plan.periods_s, plan.phases_rad))
    return np.minimum(1.0, tau) * a * (np.sin(2 * np.pi * tau / p + ph) - np.sin(ph))
