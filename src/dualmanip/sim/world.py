"""The tabletop cell: floor, table, lights, the robot at the table edge and the two RGB-D cameras.

:func:`build_world_xml` assembles one MJCF string. Task scenes (later) pass their objects, assets,
actuators and equality constraints as :class:`SceneExtras` fragments, so every scene shares the same
robot, table and cameras.

World frame: origin at the robot's base on the table top (z = 0), +x across the table away from the
robot. The fixed camera stands opposite the robot, elevated, looking back at the workspace.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dualmanip.cell import CAMERAS, FIXED_CAMERA
from dualmanip.geometry import look_at_rotation, xyaxes_attr
from dualmanip.robot import mjcf as robot_mjcf
from dualmanip.robot.spec import IIWA14, Q_HOME_RAD

# A comfortable "ready" posture: TCP about 0.55 m in front of the base, 0.35 m above the table,
# pointing straight down, elbow up.


@dataclass(frozen=True)
class TableSpec:
    """Table top (z = 0) extents in the world frame, metres."""

    x_range_m: tuple[float, float] = (-0.25, 1.25)
    y_range_m: tuple[float, float] = (-0.75, 0.75)
    thickness_m: float = 0.04
    height_m: float = 0.75  # floor to table top


@dataclass(frozen=True)
class FixedCameraSpec:
    pos_world_m: tuple[float, float, float] = (1.3, 0.0, 0.8)
    target_world_m: tuple[float, float, float] = (0.55, 0.0, 0.0)
    fovy_deg: float = 52.0


@dataclass(frozen=True)
class SceneExtras:
    """MJCF fragments a task adds to the cell."""

    assets: str = ""
    defaults: str = ""
    worldbody: str = ""
    actuators: str = ""
    equality: str = ""
    contact: str = ""
    tendons: str = ""
    sensors: str = ""
    # Asset files the fragments name (``file="…"``), in memory: (name, bytes) pairs handed to the compiler
    # (``sim.textures`` draws the snake's textures this way); nothing is read from disk.
    files: tuple[tuple[str, bytes], ...] = ()


@dataclass(frozen=True)
class WorldSpec:
    table: TableSpec = field(default_factory=TableSpec)
    fixed_camera: FixedCameraSpec = field(default_factory=FixedCameraSpec)
    timestep_s: float = 0.002
    render_width_px: int = 320
    render_height_px: int = 240
    coupled_fingers: bool = True  # the 2F-140's fingers move as one (robot.mjcf.robot_equality_xml)


def build_world_xml(
    spec: WorldSpec = WorldSpec(), extras: SceneExtras = SceneExtras(), *, model_name: str = "cell"
) -> str:
    t = spec.table
    cx, cy = (t.x_range_m[0] + t.x_range_m[1]) / 2, (t.y_range_m[0] + t.y_range_m[1]) / 2
    hx, hy = (t.x_range_m[1] - t.x_range_m[0]) / 2, (t.y_range_m[1] - t.y_range_m[0]) / 2
    cam = spec.fixed_camera
    cam_R = look_at_rotation(np.array(cam.pos_world_m), np.array(cam.target_world_m))
    return f"""<mujoco model="{model_name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{spec.timestep_s}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <size memory="64M"/>
  <visual>
    <global offwidth="{max(640, spec.render_width_px)}" offheight="{max(480, spec.render_height_px)}"/>
    <quality shadowsize="2048"/>
    <map znear="0.01" zfar="10"/>
  </visual>
  <asset>
    <texture name="floor_tex" type="2d" builtin="checker" rgb1="0.32 0.34 0.38" rgb2="0.26 0.28 0.3"
             width="256" height="256"/>
    <material name="floor_mat" texture="floor_tex" texrepeat="8 8"/>
    <texture name="table_tex" type="2d" builtin="flat" rgb1="0.62 0.5 0.38" mark="random" random="0.15"
             markrgb="0.5 0.4 0.3" width="256" height="256"/>
    <material name="table_mat" texture="table_tex" texrepeat="3 3" specular="0.1"/>
    {extras.assets}
  </asset>
  <default>
    {robot_mjcf.robot_defaults_xml()}
    {extras.defaults}
  </default>
  <worldbody>
    <light name="key" pos="0.6 -0.8 2.2" dir="0 0.5 -1" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <light name="fill" pos="0.6 0.8 2.0" dir="0 -0.4 -1" diffuse="0.35 0.35 0.35" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 {-t.height_m}" size="3 3 0.1" material="floor_mat"/>
    <geom name="table" type="box" pos="{cx:.6g} {cy:.6g} {-t.thickness_m / 2:.6g}"
          size="{hx:.6g} {hy:.6g} {t.thickness_m / 2:.6g}" material="table_mat" friction="0.9 0.01 0.001"/>
    <camera name="{FIXED_CAMERA}" pos="{" ".join(map(str, cam.pos_world_m))}" xyaxes="{xyaxes_attr(cam_R)}"
            fovy="{cam.fovy_deg}"/>
    {robot_mjcf.arm_xml()}
    {extras.worldbody}
  </worldbody>
  <tendon>{extras.tendons}</tendon>
  <equality>{robot_mjcf.robot_equality_xml(coupled_fingers=spec.coupled_fingers)}
    {extras.equality}</equality>
  <contact>
    {robot_mjcf.robot_contact_excludes_xml()}
    {extras.contact}
  </contact>
  <actuator>
{robot_mjcf.robot_actuators_xml()}
    {extras.actuators}
  </actuator>
  <sensor>{robot_mjcf.robot_sensors_xml()}
    {extras.sensors}
  </sensor>
</mujoco>"""


def home_qpos_prefix() -> np.ndarray:
    """Arm home posture followed by both fingers fully open (the first 9 qpos of every cell)."""
    g = robot_mjcf.ROBOTIQ_2F140.max_half_opening_m
    return np.array([*Q_HOME_RAD, g, g])


__all__ = ["CAMERAS", "FIXED_CAMERA", "IIWA14", "Q_HOME_RAD", "SceneExtras", "WorldSpec", "build_world_xml"]
