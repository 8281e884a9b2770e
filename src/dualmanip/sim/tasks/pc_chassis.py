"""The PC chassis shared by the three assembly tasks: MJCF builder, slot/mount geometry and checks.

A compact mid-tower lying open on its side on the table: a steel tray with the rear (I/O) wall and one
side wall standing up, and a micro-ATX motherboard on standoffs carrying a DIMM slot (latch towers at
both ends), a PCIe x16 slot with a rear bracket window, and, beside the board, a 120 mm fan mount (a
seat plate bounded by four L-shaped corner posts).

Frames (metres): chassis ``C`` — origin at the tray's centre on the table top, x towards the rear wall,
y across, z up. Each slot body (``pc_ram_slot``, ``pc_pcie_slot``) has its frame at the centre of the
groove's opening (rail tops), x along the slot, y across the gap, z up; the groove floor is at
z = -depth. The fan mount's frame (``pc_fan_mount``) is at the seat's top surface centre, z up.

Slots are built from chamfered walls (a 1 mm 45-degree lead-in on every inner top edge), so an object
that arrives within about a millimetre of the axis is guided in, as on a real connector.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dualmanip.geometry import invert_T, make_T, rotation_angle_rad
from dualmanip.scene import ObjectEntry, Region
from dualmanip.sim.tasks.base import SuccessResult, TaskState
from dualmanip.sim.tasks.common import (
    REACH_X_M,
    REACH_Y_M,
    LayoutError,
    in_reach,
    pos_attr,
    pose_xyz_yaw,
    quat_attr,
    yaw_matrix,
)
from dualmanip.types import FloatArray

CHASSIS_BODY = "pc_chassis"
RAM_SLOT_BODY = "pc_ram_slot"
PCIE_SLOT_BODY = "pc_pcie_slot"
FAN_MOUNT_BODY = "pc_fan_mount"
GRIPPER_BODIES = ("finger_left_body", "finger_right_body")
Span = tuple[float, float]


@dataclass(frozen=True)
class SlotSpec:
    """A connector slot: a groove ``length_m`` x ``gap_m`` x ``depth_m`` between chamfered rails.

    ``housing_m``: rail-top height above what the slot stands on. ``tower_m`` > 0 adds latch towers at
    both ends that continue the groove's walls upward by that much over ``tower_overlap_m`` of each end.
    """

    length_m: float
    gap_m: float
    depth_m: float
    housing_m: float
    rail_m: float = 0.0025
    end_m: float = 0.003
    chamfer_m: float = 0.001
    tower_m: float = 0.0
    tower_overlap_m: float = 0.004


# Modules: DDR4 DIMM 133.35 x 31.25 mm, PCB 1.3 mm (chips make it 4.5 mm); compact GPU PCB 1.6 mm with an
# 85 mm x16 edge connector. Clearances (total, across / along): DIMM 2.0 / 3.0 mm, PCIe 2.0 / 3.0 mm.
RAM_PCB_M = 0.0013
RAM_LENGTH_M = 0.133
GPU_PCB_M = 0.0016
GPU_TAB_LENGTH_M = 0.085
DIMM_SLOT = SlotSpec(RAM_LENGTH_M + 0.003, RAM_PCB_M + 0.002, 0.008, 0.0105, end_m=0.004, tower_m=0.020)
PCIE_SLOT = SlotSpec(GPU_TAB_LENGTH_M + 0.003, GPU_PCB_M + 0.002, 0.008, 0.011)

TRAY_HALF_M = (0.13, 0.21)
TRAY_T_M = 0.003
WALL_H_M = 0.07
MB_CENTRE_M = (0.0, -0.065)
MB_HALF_M = (0.115, 0.13)
MB_TOP_M = TRAY_T_M + 0.006 + 0.0016  # tray, 6 mm standoffs, 1.6 mm board
FAN_SIZE_M = 0.120
FAN_SEAT_INNER_M = FAN_SIZE_M + 0.004  # 2 mm clearance each side between the corner posts
FAN_POST_H_M = 0.012
FAN_SEAT_T_M = 0.003
# Where the card's bracket sits along the PCIe slot (x, slot frame) and how far it spans across (y).
GPU_BRACKET_X_M = 0.0631
GPU_BRACKET_Y_M = (-0.0378, 0.0022)

T_CHASSIS_RAM_SLOT = pose_xyz_yaw(-0.05, -0.01, MB_TOP_M + DIMM_SLOT.housing_m, np.pi / 2)
T_CHASSIS_PCIE_SLOT = pose_xyz_yaw(0.112 - GPU_BRACKET_X_M, -0.10, MB_TOP_M + PCIE_SLOT.housing_m, 0.0)
T_CHASSIS_FAN_MOUNT = pose_xyz_yaw(0.0, 0.14, TRAY_T_M + FAN_SEAT_T_M, 0.0)

# Layout: the chassis sits front-right of the robot; objects start to its left, inside a radius the arm
# reaches comfortably with a top-down grasp.
CHASSIS_XY_M = (0.56, -0.12)
CHASSIS_JITTER_M = 0.05
CHASSIS_YAW_JITTER_RAD = np.deg2rad(15.0)
MAX_GRASP_RADIUS_M = 0.68


def _box(
    name: str,
    centre: FloatArray | Sequence[float],
    half: FloatArray | Sequence[float],
    attrs: str,
    R: FloatArray | None = None,
) -> str:
    T = make_T(np.eye(3) if R is None else R, np.asarray(centre, float))
    q = "" if R is None else f' quat="{quat_attr(T)}"'
    size = " ".join(f"{abs(v):.6g}" for v in half)
    return f'<geom name="{name}" type="box" pos="{pos_attr(T)}"{q} size="{size}" {attrs}/>'


@dataclass(frozen=True)
class WallStyle:
    """How a family of chamfered walls is built: geom attributes, thickness, lead-in, frame offset."""

    attrs: str
    thick_m: float
    chamfer_m: float = 0.001
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def wall(self, name: str, along: int, centre: float, half: float, face: float, sign: int, z: Span) -> str:
        """A wall running along axis ``along`` (0 = x, 1 = y) over ``centre`` +- ``half``, its inner face
        at ``face`` on the other axis with material towards ``sign``, from height ``z[0]`` to ``z[1]``, and
        a 45-degree lead-in on the inner top edge (a slab laid on the cut)."""
        a, k = np.eye(3)[along], np.eye(3)[2]
        e = sign * np.eye(3)[1 - along]
        c, t, (z0, z1) = self.chamfer_m, self.thick_m, z
        base = np.asarray(self.origin) + a * centre + np.eye(3)[1 - along] * face
        lo_c, lo_h = base + e * t / 2 + k * (z0 + z1 - c) / 2, a * half + e * t / 2 + k * (z1 - z0 - c) / 2
        hi_c, hi_h = base + e * (t + c) / 2 + k * (z1 - c / 2), a * half + e * (t - c) / 2 + k * c / 2
        lo, hi = _box(f"{name}_lo", lo_c, lo_h, self.attrs), _box(f"{name}_hi", hi_c, hi_h, self.attrs)
        u, n_in = (e + k) / np.sqrt(2.0), (k - e) / np.sqrt(2.0)  # along the cut; its normal, into the groove
        h = c / np.sqrt(2.0)
        mid = base + e * c / 2 + k * (z1 - c / 2) - n_in * h / 2
        slab = _box(f"{name}_ch", mid, np.array([half, h, h / 2]), self.attrs, np.stack([a, u, np.cross(a, u)], 1))
        return lo + hi + slab


def slot_geoms(prefix: str, s: SlotSpec, attrs: str, origin: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> str:
    """Geoms of a slot in its own frame (shifted by ``origin``): base, two rails, two end walls, towers."""
    hl, hg, d = s.length_m / 2, s.gap_m / 2, s.depth_m
    rail, end = WallStyle(attrs, s.rail_m, s.chamfer_m, origin), WallStyle(attrs, s.end_m, s.chamfer_m, origin)
    base_c = np.asarray(origin) + [0, 0, (-s.housing_m - d) / 2]
    out = [_box(f"{prefix}_base", base_c, [hl + s.end_m, hg + s.rail_m, (s.housing_m - d) / 2], attrs)]
    tower_half = (s.end_m + s.tower_overlap_m) / 2
    for sgn, side in ((1, "l"), (-1, "r")):
        out.append(rail.wall(f"{prefix}_rail{side}", 0, 0.0, hl + s.end_m, sgn * hg, sgn, (-d, 0.0)))
        out.append(end.wall(f"{prefix}_end{side}", 1, 0.0, hg, sgn * hl, sgn, (-d, s.tower_m)))
        if s.tower_m > 0:  # latch towers: the groove's walls continue upward over both ends
            cx = sgn * (hl + s.end_m - tower_half)
            for w, ws in ((1, "l"), (-1, "r")):
                out.append(rail.wall(f"{prefix}_tower{side}{ws}", 0, cx, tower_half, w * hg, w, (0.0, s.tower_m)))
    return "".join(out)


def chassis_assets() -> str:
    return """
    <texture name="pc_mb_tex" type="2d" builtin="checker" rgb1="0.05 0.3 0.12" rgb2="0.07 0.36 0.15" width="128"
             height="128" mark="random" random="0.08" markrgb="0.8 0.75 0.4"/>
    <material name="pc_mb_mat" texture="pc_mb_tex" texrepeat="6 6"/>
    <material name="pc_steel" rgba="0.62 0.64 0.67 1" specular="0.4"/>
    <material name="pc_dark" rgba="0.08 0.08 0.09 1"/>
    <material name="pc_socket" rgba="0.75 0.7 0.45 1"/>"""


def chassis_xml(T_world_chassis: FloatArray) -> str:
    """The chassis as one static body with child bodies for the two slots and the fan mount."""
    tx, ty = TRAY_HALF_M
    steel = 'material="pc_steel"'
    g = [
        _box("pc_tray", [0, 0, TRAY_T_M / 2], [tx, ty, TRAY_T_M / 2], steel),
        _box("pc_rear_wall", [tx - 0.0015, 0, WALL_H_M / 2], [0.0015, ty, WALL_H_M / 2], steel),
        _box("pc_side_wall", [0, -ty + 0.0015, WALL_H_M / 2], [tx, 0.0015, WALL_H_M / 2], steel),
        _box("pc_io_shield", [tx - 0.0032, -0.11, 0.03], [0.0002, 0.08, 0.022], 'material="pc_dark"'),
        _box("pc_mb", [*MB_CENTRE_M, MB_TOP_M - 0.0008], [*MB_HALF_M, 0.0008], 'material="pc_mb_mat"'),
        _box("pc_cpu_socket", [0.045, 0.01, MB_TOP_M + 0.002], [0.02, 0.02, 0.002], 'material="pc_socket"'),
    ]
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        x, y = MB_CENTRE_M[0] + sx * (MB_HALF_M[0] - 0.008), MB_CENTRE_M[1] + sy * (MB_HALF_M[1] - 0.008)
        g.append(
            f'<geom name="pc_standoff{i}" type="cylinder" pos="{x:.4g} {y:.4g} {TRAY_T_M + 0.003:.4g}" '
            f'size="0.003 0.003" material="pc_socket"/>'
        )
    dark = 'material="pc_dark"'
    ram_slot = slot_geoms("pc_dimm", DIMM_SLOT, dark)
    # Rear bracket window: two posts either side of the card's bracket hold the card upright (as the
    # rear panel's expansion-slot opening and screw do), 1.5 mm clear of the bracket's edges.
    bx, (by0, by1) = GPU_BRACKET_X_M, GPU_BRACKET_Y_M
    post = WallStyle(steel, 0.004, 0.0015)
    z_posts = (TRAY_T_M - T_CHASSIS_PCIE_SLOT[2, 3], 0.06)
    posts = post.wall("pc_bracket_post0", 0, bx, 0.004, by1 + 0.0015, 1, z_posts) + post.wall(
        "pc_bracket_post1", 0, bx, 0.004, by0 - 0.0015, -1, z_posts
    )
    pcie_slot = slot_geoms("pc_pcie", PCIE_SLOT, dark) + posts
    half_in, arm, t = FAN_SEAT_INNER_M / 2, 0.02, 0.004
    fan = [_box("pc_fan_seat", [0, 0, -FAN_SEAT_T_M / 2], [half_in + t, half_in + t, FAN_SEAT_T_M / 2], dark)]
    h, a_c, a_h = FAN_POST_H_M / 2, half_in + t - (arm + t) / 2, (arm + t) / 2  # L-shaped corner posts
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        fan.append(_box(f"pc_fan_post{i}a", [sx * a_c, sy * (half_in + t / 2), h], [a_h, t / 2, h], steel))
        fan.append(_box(f"pc_fan_post{i}b", [sx * (half_in + t / 2), sy * a_c, h], [t / 2, a_h, h], steel))
    bodies = ""
    for name, T, geoms in (
        (RAM_SLOT_BODY, T_CHASSIS_RAM_SLOT, ram_slot),
        (PCIE_SLOT_BODY, T_CHASSIS_PCIE_SLOT, pcie_slot),
        (FAN_MOUNT_BODY, T_CHASSIS_FAN_MOUNT, "".join(fan)),
    ):
        bodies += f'<body name="{name}" pos="{pos_attr(T)}" quat="{quat_attr(T)}">{geoms}</body>'
    T = T_world_chassis
    return f'<body name="{CHASSIS_BODY}" pos="{pos_attr(T)}" quat="{quat_attr(T)}">{"".join(g)}{bodies}</body>'


def chassis_entry() -> ObjectEntry:
    return ObjectEntry(
        name="pc chassis",
        aliases=("chassis", "pc case", "computer case", "case", "motherboard", "mainboard", "computer"),
        bodies=(CHASSIS_BODY, RAM_SLOT_BODY, PCIE_SLOT_BODY, FAN_MOUNT_BODY),
        root_body=CHASSIS_BODY,
        kind="fixture",
        manipulable=False,
        regions=(
            Region("RAM slot", "the DIMM slot on the motherboard (latch towers at both ends)", (RAM_SLOT_BODY,)),
            Region("PCIe slot", "the PCIe x16 slot with the rear bracket window", (PCIE_SLOT_BODY,)),
            Region("fan mount", "the square 120 mm fan seat between four corner posts", (FAN_MOUNT_BODY,)),
            Region(
                "rear wall", "the rear I/O wall", (CHASSIS_BODY,), ((TRAY_HALF_M[0], 0, 0.035), (0.003, 0.21, 0.035))
            ),
        ),
        description="an open PC case lying on its side with a motherboard inside",
    )


# -- layout ------------------------------------------------------------------------------------------
def sample_chassis_pose(rng: np.random.Generator) -> FloatArray:
    x, y = np.asarray(CHASSIS_XY_M) + rng.uniform(-CHASSIS_JITTER_M, CHASSIS_JITTER_M, 2)
    return pose_xyz_yaw(x, y, 0.0, rng.uniform(-CHASSIS_YAW_JITTER_RAD, CHASSIS_YAW_JITTER_RAD))


def clear_of_chassis(T_world_chassis: FloatArray, xy: FloatArray, radius_m: float, margin_m: float = 0.02) -> bool:
    """Whether a disc of ``radius_m`` at ``xy`` stays ``margin_m`` clear of the chassis' footprint."""
    p = (invert_T(T_world_chassis) @ np.array([xy[0], xy[1], 0.0, 1.0]))[:2]
    d = np.maximum(np.abs(p) - np.asarray(TRAY_HALF_M), 0.0)
    return bool(np.linalg.norm(d) > radius_m + margin_m)


def placeable_xy(T_world_chassis: FloatArray, xy: FloatArray, radius_m: float) -> bool:
    """Where an object may start or be pushed by a scene change: clear of the chassis and well inside the
    reach of a top-down grasp (4 cm in from the workspace's edges, since a soft drag overshoots a little)."""
    in_radius = float(np.hypot(*xy)) <= MAX_GRASP_RADIUS_M
    return in_reach(xy, 0.04) and in_radius and clear_of_chassis(T_world_chassis, xy, radius_m)


def sample_clear_xy(
    rng: np.random.Generator, T_world_chassis: FloatArray, radius_m: float, tries: int = 500
) -> FloatArray:
    """An object position in comfortable reach whose bounding disc clears the chassis."""
    for _ in range(tries):
        xy = np.array([rng.uniform(*REACH_X_M), rng.uniform(*REACH_Y_M)])
        if placeable_xy(T_world_chassis, xy, radius_m):
            return xy
    raise LayoutError(f"no position clear of the chassis for a {radius_m:.2f} m object after {tries} tries")


# -- insertion: release pose and success ----------------------------------------------------------------
_RZ_PI = make_T(yaw_matrix(np.pi), np.zeros(3))


@dataclass(frozen=True)
class Insertion:
    """A module going into a slot. The module's frame sits at the middle of its contact edge's bottom line
    (x along the edge, z up); ``symmetric``: the slot has no key, either way round counts."""

    label: str
    body: str
    slot_body: str
    slot_label: str
    spec: SlotSpec
    edge_length_m: float
    edge_thickness_m: float
    symmetric: bool
    max_tilt_rad: float = np.deg2rad(5.0)
    release_above_m: float = 0.001  # let go just short of the floor: it drops home instead of being rammed

    def release(self, state: TaskState, T_world_tcp: FloatArray, T_tcp_object: FloatArray) -> FloatArray:
        """``T_world_tcp`` that holds the module aligned with the slot, its edge just above the floor."""
        lift = np.array([0.0, 0.0, -self.spec.depth_m + self.release_above_m])
        T_target = state.T_world(self.slot_body) @ make_T(np.eye(3), lift)
        options = [T_target] + ([T_target @ _RZ_PI] if self.symmetric else [])
        cands = [T @ invert_T(T_tcp_object) for T in options]
        return min(cands, key=lambda T: rotation_angle_rad(T[:3, :3], T_world_tcp[:3, :3]))

    def result(self, state: TaskState) -> SuccessResult:
        s, name, slot = self.spec, self.label, self.slot_label
        T = invert_T(state.T_world(self.slot_body)) @ state.T_world(self.body)
        if self.symmetric and T[0, 0] < 0:
            T = T @ _RZ_PI
        lat_tol = (s.gap_m - self.edge_thickness_m) / 2 + 0.0005  # clearance + 0.5 mm of contact softness
        ax_tol = (s.length_m - self.edge_length_m) / 2 + 0.0005
        ax, lat = 1000 * T[0, 3], 1000 * T[1, 3]
        if abs(lat) > 1000 * lat_tol or abs(ax) > 1000 * ax_tol:
            return SuccessResult(
                False,
                f"{name}'s contact edge is not in the {slot}: {lat:.1f} mm across and {ax:.1f} mm along the slot "
                f"from its centre (tolerance +-{1000 * lat_tol:.1f} / +-{1000 * ax_tol:.1f} mm)",
                "across the slot" if abs(lat) > 1000 * lat_tol else "placement off",
            )
        ends = T @ np.array([[-self.edge_length_m / 2, 0, 0, 1], [self.edge_length_m / 2, 0, 0, 1]]).T
        depth, need = -float(np.max(ends[2])), 0.7 * s.depth_m  # the shallower end counts
        if depth < need:
            of = f"(needs {1000 * need:.1f} of {1000 * s.depth_m:.0f} mm)"
            return SuccessResult(False, f"{name} is only {1000 * depth:.1f} mm into the {slot} {of}", "seated short")
        tilt = rotation_angle_rad(T[:3, :3], np.eye(3))
        if tilt > self.max_tilt_rad:
            limit = f"(max {np.rad2deg(self.max_tilt_rad):.0f})"
            return SuccessResult(
                False, f"{name} is tilted {np.rad2deg(tilt):.1f} deg from the {slot}'s axis {limit}", "tilted"
            )
        if state.speed(self.body) > 0.05:
            return SuccessResult(False, f"{name} is still moving", "still moving")
        if state.in_contact((self.body,), GRIPPER_BODIES):
            return SuccessResult(False, f"{name} is still in the gripper", "not released")
        return SuccessResult(True, f"{name} is seated {1000 * depth:.1f} mm deep in the {slot}")
