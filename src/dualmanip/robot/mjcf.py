"""MJCF of the KUKA LBR iiwa 14 R820 and a Robotiq 2F-140-sized gripper, authored from public figures.

At the zero configuration the arm stands straight up along +z: J1, J3, J5, J7 turn about z and J2, J4,
J6 about y (J4 about -y, as on the real arm). Collision capsules enclose each link's housing (radii from
the data sheet's outline drawing, rounded up), so self- and scene-collision is not optimistic.

Names used by the rest of the package: joints ``iiwa_j1`` … ``iiwa_j7``, actuators ``iiwa_a1`` …,
fingers ``finger_left`` / ``finger_right`` (slide joints, value = half-opening in metres), site ``tcp``
(z = approach, y = closing axis), bodies ``gripper`` and ``iiwa_link1`` … ``iiwa_link7``, camera
``wrist``.
"""

from __future__ import annotations

import numpy as np

from dualmanip.geometry import look_at_rotation, xyaxes_attr
from dualmanip.robot.spec import IIWA14, ROBOTIQ_2F140, GripperSpec, IiwaSpec

ARM_JOINTS = tuple(f"iiwa_j{i}" for i in range(1, 8))
ARM_ACTUATORS = tuple(f"iiwa_a{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_left", "finger_right")
FINGER_ACTUATORS = ("finger_left_a", "finger_right_a")
FINGER_PAD_GEOMS = ("pad_left", "pad_right")
TCP_SITE = "tcp"
WRIST_CAMERA = "wrist"
# The wrist's force/torque reading: a site at the flange with the TCP's axes, and its two sensors.
FT_SITE = "wrist_ft"
FT_SENSORS = ("wrist_force", "wrist_torque")

# Position-servo gains per joint (N m / rad) and damping; stiff enough to track within ~1 mrad under
# gravity compensation, soft enough to stay stable at a 2 ms step with the implicit integrator.
_KP = (4000, 4000, 2500, 2500, 1200, 800, 400)
_KV = (120, 120, 80, 80, 40, 25, 12)
# Collision capsule radius per link (m).
_LINK_RADIUS = (0.075, 0.072, 0.068, 0.068, 0.062, 0.06, 0.048)
_LINK_INERTIA = (
    (0.10, 0.09, 0.02),
    (0.05, 0.044, 0.018),
    (0.08, 0.075, 0.01),
    (0.03, 0.029, 0.01),
    (0.02, 0.018, 0.005),
    (0.005, 0.0047, 0.0036),
    (0.001, 0.001, 0.001),
)


def _f(*v: float) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def _link_segments(s: IiwaSpec) -> list[tuple[float, str]]:
    """(offset from the parent joint along z, joint axis) for J1 … J7."""
    j2 = s.base_to_j2_m - s.j1_height_m
    j4 = s.j2_to_j4_m - s.j3_offset_m
    j6 = s.j4_to_j6_m - s.j5_offset_m
    return [
        (s.j1_height_m, "0 0 1"),
        (j2, "0 1 0"),
        (s.j3_offset_m, "0 0 1"),
        (j4, "0 -1 0"),
        (s.j5_offset_m, "0 0 1"),
        (j6, "0 1 0"),
        (s.j7_offset_m, "0 0 1"),
    ]


def gripper_xml(g: GripperSpec = ROBOTIQ_2F140, *, wrist_camera_fovy_deg: float = 70.0) -> str:
    """The gripper body, attached at the flange. Its frame: z along the approach, y the closing axis."""
    hx, hy = g.housing_half_extent_m
    hz = g.housing_height_m / 2.0
    pad_hz = g.pad_length_m / 2.0
    pad_hx = g.pad_width_m / 2.0
    pad_hy = g.pad_thickness_m / 2.0
    fin_hy = g.finger_thickness_m / 2.0
    fin_hz = g.finger_length_m / 2.0
    pad_z = g.tcp_offset_m - g.housing_height_m  # pad centre below the finger root
    fingers = []
    for name, sign in (("left", 1), ("right", -1)):
        fingers.append(f"""
      <body name="finger_{name}_body" pos="0 0 {g.housing_height_m:.6g}" gravcomp="1">
        <joint name="finger_{name}" type="slide" axis="0 {sign} 0" range="0 {g.max_half_opening_m:.6g}"
               damping="15" armature="0.01" limited="true"/>
        <inertial pos="0 {sign * 0.01:.4g} {fin_hz:.4g}" mass="0.12" diaginertia="2e-4 2e-4 3e-5"/>
        <geom name="finger_{name}_link" type="box" class="robot_collision"
              pos="0 {sign * (g.pad_thickness_m + fin_hy):.6g} {fin_hz:.6g}" size="{_f(pad_hx + 0.004, fin_hy, fin_hz)}"
              rgba="0.15 0.15 0.15 1"/>
        <geom name="pad_{name}" type="box" class="pad" pos="0 {sign * pad_hy:.6g} {pad_z:.6g}"
              size="{_f(pad_hx, pad_hy, pad_hz)}"/>
      </body>""")
    cam_pos = np.array([hx + 0.055, 0.0, 0.05])
    cam_R = look_at_rotation(cam_pos, np.array([0.0, 0.0, g.tcp_offset_m + 0.3]), up=np.array([1.0, 0.0, 0.0]))
    return f"""
    <body name="gripper" pos="0 0 0" gravcomp="1">
      <inertial pos="0 0 {hz:.4g}" mass="1.0" diaginertia="0.006 0.004 0.004"/>
      <geom name="gripper_coupling" type="cylinder" class="robot_collision" pos="0 0 0.007" size="0.038 0.007"
            rgba="0.2 0.2 0.2 1"/>
      <geom name="gripper_housing" type="box" class="robot_collision" pos="0 0 {hz + 0.007:.6g}"
            size="{_f(hx, hy, hz - 0.007)}" rgba="0.25 0.25 0.28 1"/>
      <site name="{TCP_SITE}" pos="0 0 {g.tcp_offset_m:.6g}" size="0.006" rgba="1 0.2 0.2 0.6" group="3"/>
      <site name="{FT_SITE}" pos="0 0 0" size="0.004" group="4"/>
      <camera name="{WRIST_CAMERA}" pos="{_f(*cam_pos)}" xyaxes="{xyaxes_attr(cam_R)}" fovy="{wrist_camera_fovy_deg}"/>
      {"".join(fingers)}
    </body>"""


def arm_xml(s: IiwaSpec = IIWA14, g: GripperSpec = ROBOTIQ_2F140) -> str:
    """The arm's kinematic tree with the gripper at the flange; base at the including frame's origin."""
    segs = _link_segments(s)
    next_offsets = [segs[i + 1][0] for i in range(6)] + [s.j6_to_flange_m - s.j7_offset_m]
    opening = ""
    closing = ""
    for i, ((offset, axis), length) in enumerate(zip(segs, next_offsets, strict=True)):
        lim = s.q_limits_rad[i]
        r = _LINK_RADIUS[i]
        # The capsule spans the link from just above its joint to just below the next one, so the joint
        # housings overlap as on the real arm while adjacent links (parent/child) never collide.
        z0, z1 = 0.02 + (r if i == 0 else 0.0), max(length - 0.02, 0.03)
        opening += f"""
    <body name="iiwa_link{i + 1}" pos="0 0 {offset:.6g}" gravcomp="1">
      <joint name="{ARM_JOINTS[i]}" axis="{axis}" range="{-lim:.6f} {lim:.6f}" limited="true"
             damping="0.5" armature="0.1"/>
      <inertial pos="0 0 {length / 2:.4g}" mass="{s.link_masses_kg[i]}" diaginertia="{_f(*_LINK_INERTIA[i])}"/>
      <geom name="iiwa_link{i + 1}_geom" type="capsule" class="robot_collision" fromto="0 0 {z0:.4g} 0 0 {z1:.4g}"
            size="{r}" rgba="{"1 0.45 0.05 1" if i % 2 else "0.85 0.85 0.85 1"}"/>"""
        closing += "\n    </body>"
    flange = f"""
    <body name="iiwa_flange" pos="0 0 {next_offsets[-1]:.6g}" gravcomp="1">
      {gripper_xml(g)}
    </body>"""
    base = f"""
  <body name="iiwa_base" pos="0 0 0">
    <geom name="iiwa_base_geom" type="cylinder" class="robot_collision" pos="0 0 {s.j1_height_m / 2:.4g}"
          size="0.11 {s.j1_height_m / 2:.4g}" rgba="0.3 0.3 0.3 1"/>"""
    return base + opening + flange + closing + "\n  </body>"


def robot_defaults_xml() -> str:
    return """
    <default class="robot_collision">
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.01 0.001" group="0"/>
    </default>
    <default class="pad">
      <geom contype="1" conaffinity="1" condim="4" friction="1.6 0.02 0.002" solref="0.004 1"
            solimp="0.95 0.99 0.001" rgba="0.05 0.05 0.05 1" priority="1"/>
    </default>"""


def robot_actuators_xml(s: IiwaSpec = IIWA14, g: GripperSpec = ROBOTIQ_2F140) -> str:
    lines = []
    for i, (j, a) in enumerate(zip(ARM_JOINTS, ARM_ACTUATORS, strict=True)):
        lim, tau = s.q_limits_rad[i], s.torque_limits_nm[i]
        lines.append(
            f'    <position name="{a}" joint="{j}" kp="{_KP[i]}" kv="{_KV[i]}" ctrlrange="{-lim:.6f} {lim:.6f}"'
            f' forcerange="{-tau} {tau}"/>'
        )
    for j, a in zip(FINGER_JOINTS, FINGER_ACTUATORS, strict=True):
        # A stiff position servo whose force saturates at the grip force: when the pads meet an object the
        # servo error grows and the squeeze is the (limited) grip force, as on the 2F-140.
        lines.append(
            f'    <position name="{a}" joint="{j}" kp="3000" kv="30" ctrlrange="0 {g.max_half_opening_m:.6g}"'
            f' forcerange="{-g.grip_force_n} {g.grip_force_n}"/>'
        )
    return "\n".join(lines)


def robot_equality_xml(*, coupled_fingers: bool) -> str:
    """The fingers' coupling. The 2F-140 drives both fingers from one motor through its linkage, so they
    move as one, mirrored about the gripper's centre line, and a held part cannot shift along the closing
    axis. ``coupled_fingers=False`` leaves two independent servos: on a part more than 40 mm wider than the
    commanded opening (a fan, commanded shut) each saturates at the grip force, and the pair (part and
    fingers) floats along the closing axis under any sideways load: a 120 mm fan drifts 10 mm in the carry."""
    if not coupled_fingers:
        return ""
    left, right = FINGER_JOINTS
    return f"""
    <joint name="finger_coupling" joint1="{left}" joint2="{right}" polycoef="0 1 0 0 0" solref="0.005 1"/>"""


def robot_sensors_xml() -> str:
    """Force and torque between the flange and the gripper, in the gripper's (the TCP's) axes: what a
    wrist F/T sensor, or the iiwa's joint-torque estimate of the external wrench, reads."""
    force, torque = FT_SENSORS
    return f"""
    <force name="{force}" site="{FT_SITE}"/>
    <torque name="{torque}" site="{FT_SITE}"/>"""


def robot_contact_excludes_xml() -> str:
    """Pairs that touch by construction (gripper housing on the last link, the base on the table)."""
    return """
    <exclude body1="iiwa_link7" body2="gripper"/>
    <exclude body1="iiwa_link6" body2="gripper"/>
    <exclude body1="iiwa_link5" body2="iiwa_link7"/>
    <exclude body1="iiwa_base" body2="iiwa_link2"/>
    <exclude body1="gripper" body2="finger_left_body"/>
    <exclude body1="gripper" body2="finger_right_body"/>"""


def robot_model_xml(s: IiwaSpec = IIWA14, g: GripperSpec = ROBOTIQ_2F140) -> str:
    """The robot alone (its base at the world origin, no cell, no objects): what the robot knows of itself,
    for its kinematics and its self-filter, on a real cell as in simulation."""
    return f"""<mujoco model="iiwa14_2f140">
  <compiler angle="radian" autolimits="true"/>
  <default>{robot_defaults_xml()}
  </default>
  <worldbody>{arm_xml(s, g)}
  </worldbody>
</mujoco>"""
