"""snake-placement — "put a soft snake into a bowl".

Task description
    A soft plush toy snake (40 cm long, 2.7 cm thick, 90 g; green and yellow bands with a red-brown or
    blue dorsal stripe on each, tapered tail, eyes)
    lies curved on the table; the robot pinches it at the middle, lifts it (both halves dangle) and lowers
    it into a wide flared bowl (radius 11 cm at the floor, 13.3 cm inside the rim, 7 cm tall), where it piles.
    The snake is a chain of 13 capsules on ball joints (MuJoCo 4 has no ``<composite>``); the root body
    ``snake_seg6`` (the middle) carries the freejoint, ``snake_seg0`` is the head and ``snake_seg12`` the
    tail tip. Its rest shape (all joints zero) is straight along the root's +x (towards the head).
Randomisations
    Snake position, heading and a gentle C or S curve (initial ball-joint angles about the table normal,
    applied through :meth:`Task.initial_joint_qpos`); bowl position, clear of the whole snake.
    Single-change: during the approach, two hands on the body 9 cm either side of the middle drag the
    snake 5-20 cm, turn it up to 90 degrees and bend it at the middle by 40-90 degrees (the curvature at
    the grasp changes). Continuous: the snake keeps moving and turning on a smooth seeded path while the
    bend at its middle oscillates (30-60 degrees amplitude), until it is grasped.
Success conditions
    At least 10 of the 13 segments (75 %), the middle segment among them, lie inside the bowl (centre
    within the rim's inner radius and below the rim), the snake is at rest, and no part of it touches the
    gripper.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dualmanip.geometry import make_T
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.sim.perturbation import PerturbationPlan, perturber_xml
from dualmanip.sim.tasks.base import Layout, Setting, SuccessResult, Task, TaskState
from dualmanip.sim.tasks.common import (
    BOWL_ENTRY,
    REACH_X_M,
    REACH_Y_M,
    LayoutError,
    container_xml,
    drop_above,
    in_reach,
    nearest_symmetric,
    pos_attr,
    pose_xyz_yaw,
    quat_attr,
)
from dualmanip.sim.tasks.registry import register_task
from dualmanip.sim.textures import cube_texture_png
from dualmanip.sim.world import SceneExtras
from dualmanip.types import FloatArray

N_SEG = 13
MID = N_SEG // 2  # the root segment: the grasp region's centre
SPACING_M = 0.029  # joint-to-joint length of a segment
# Capsule radius per segment (m): a slightly fatter head, a body 2.7 cm thick, a tapering tail.
RADII_M = (0.0145, *([0.0135] * 8), 0.0125, 0.0112, 0.0098, 0.0082)
MASS_KG = 0.09
_VOLUME_M3 = sum(np.pi * r**2 * SPACING_M + 4 / 3 * np.pi * r**3 for r in RADII_M)
# Floppy plush: weak springs keep the rest shape straight yet let a pose on the table hold by friction (at
# 0.02 N m/rad each dropped half sprang straight in the bowl and pushed the tail over the rim); damping and a
# little armature keep the 7 g links stable at a 2 ms step and under the perturber's weld.
JOINT_ATTRS = 'stiffness="0.005" damping="0.005" armature="2e-6"'
SEGS = tuple(f"snake_seg{i}" for i in range(N_SEG))
JOINTS = {i: f"snake_j{i}" for i in range(N_SEG) if i != MID}
HEAD = SEGS[0]
BEND_ARM = 3  # the perturber's hands hold the segments this far either side of the middle
# Colours (RGB, 0-1). The bands alternate by segment. The dorsal stripes (over the middle of every segment's back,
# in a colour of their own per band) make a segment's spin about its own axis visible: without them the snake
# looks the same however each capsule has rolled, and no camera can tell where its material went. Two stripe
# colours, not one: with one red-brown stripe on every segment a dev episode's fit slid by two segments.
GREEN_RGB = (0.2, 0.6, 0.15)
YELLOW_RGB = (0.95, 0.85, 0.2)
GREEN_STRIPE_RGB = (0.55, 0.14, 0.1)  # red-brown
YELLOW_STRIPE_RGB = (0.15, 0.25, 0.7)  # blue
STRIPE_WIDTH = 1 / 3  # of the cube face: 2 atan(1/3), about 37 degrees of the circumference
BOWL_RADIUS_M = 0.11  # floor radius
BOWL_HEIGHT_M = 0.07
BOWL_FLARE_RAD = 0.35
BOWL_WALL_M = 0.006
RIM_RADIUS_M = BOWL_RADIUS_M + BOWL_HEIGHT_M * np.tan(BOWL_FLARE_RAD) - BOWL_WALL_M / 2  # inner, at the rim
MIN_IN_BOWL = int(np.ceil(0.75 * N_SEG))
# Middle height while carried in: a dangling half (20 cm) clears the rim by 7 cm before the place primitive's
# 12 cm clearance is even added.
CARRY_Z_M = BOWL_HEIGHT_M + 0.2 + 0.07
RELEASE_Z_M = 0.06  # middle height at release: the dangling halves have folded onto the floor


def parent(i: int) -> int:
    """Index of segment ``i``'s parent in the tree rooted at the middle."""
    return i + 1 if i < MID else i - 1


def planar_chain(xy_mid: FloatArray, yaw_mid_rad: float, bends_rad: FloatArray) -> tuple[FloatArray, FloatArray]:
    """World (x, y) (N, 2) and heading (N,) of every segment when the snake lies flat.

    ``bends_rad[j]`` (N-1,) is the heading change from segment j+1 to segment j (walking towards the head)
    at the joint between them; a constant sign curls a C, a sign change an S.
    """
    heading = np.empty(N_SEG)
    xy = np.empty((N_SEG, 2))
    heading[MID], xy[MID] = yaw_mid_rad, xy_mid
    half = SPACING_M / 2

    def u(a: float) -> FloatArray:
        return np.array([np.cos(a), np.sin(a)])

    for i in range(MID - 1, -1, -1):  # head side: +x of the parent
        heading[i] = heading[i + 1] + bends_rad[i]
        xy[i] = xy[i + 1] + half * u(heading[i + 1]) + half * u(heading[i])
    for i in range(MID + 1, N_SEG):  # tail side: -x of the parent
        heading[i] = heading[i - 1] - bends_rad[i - 1]
        xy[i] = xy[i - 1] - half * u(heading[i - 1]) - half * u(heading[i])
    return xy, heading


def _point_segment_dist(p: FloatArray, a: FloatArray, b: FloatArray) -> float:
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - a - t * ab))


def _texture_files() -> tuple[tuple[str, bytes], ...]:
    """The bands' cube textures: band colour all round but for the dorsal stripe across the ``R`` face (a
    capsule laid along its body's x has its local +x, the cube's right face, pointing up at rest)."""
    return tuple(
        (
            f"snake_{band}.png",
            cube_texture_png(rgb, {"R": (stripe, STRIPE_WIDTH)}, mark_rgb=mark, mark_fraction=0.25, seed=k),
        )
        for k, (band, rgb, stripe, mark) in enumerate(
            (
                ("green", GREEN_RGB, GREEN_STRIPE_RGB, (0.05, 0.2, 0.05)),
                ("yellow", YELLOW_RGB, YELLOW_STRIPE_RGB, (0.55, 0.35, 0.05)),
            )
        )
    )


def _segment_xml(i: int, inner: str, T_world_root: FloatArray | None = None) -> str:
    """MJCF of segment ``i`` wrapping its children ``inner``; the root gets its world pose and the freejoint."""
    r = RADII_M[i]
    h = SPACING_M / 2
    dz = r - RADII_M[MID]  # belly flat: every capsule's underside at the same height in the rest shape
    mass = MASS_KG * (np.pi * r**2 * 2 * h + 4 / 3 * np.pi * r**3) / _VOLUME_M3
    mat = "snake_green" if i % 2 == 0 else "snake_yellow"
    if T_world_root is not None:
        head = f'pos="{pos_attr(T_world_root)}" quat="{quat_attr(T_world_root)}"'
        joint = '<freejoint name="snake_free"/>'
    else:
        side = 1.0 if i < MID else -1.0  # head side sits at +x of its parent
        head = f'pos="{side * SPACING_M:.6g} 0 0"'
        joint = f'<joint name="{JOINTS[i]}" type="ball" pos="{-side * h:.6g} 0 0" {JOINT_ATTRS}/>'
    eyes = "".join(  # visual only: no contacts, negligible mass
        f'<geom type="sphere" pos="{h + 0.006:.4g} {y} {dz + 0.0085:.4g}" size="0.0032" rgba="0.05 0.05 0.05 1" '
        f'contype="0" conaffinity="0" mass="0.0002"/>'
        for y in ((-0.0075, 0.0075) if i == 0 else ())
    )
    return (
        f'<body name="{SEGS[i]}" {head}>{joint}'
        f'<geom name="{SEGS[i]}_geom" class="snake" type="capsule" fromto="{-h:.6g} 0 {dz:.5g} {h:.6g} 0 {dz:.5g}" '
        f'size="{r}" material="{mat}" mass="{mass:.5g}"/>{eyes}{inner}</body>'
    )


@register_task
class SnakePlacement(Task):
    name = "snake-placement"
    instruction = "put a soft snake into a bowl"
    category = "general"
    active_object = "soft snake"

    def catalogue(self) -> Catalogue:
        return Catalogue(
            (
                ObjectEntry(
                    name="soft snake",
                    aliases=("snake", "toy snake", "plush snake", "stuffed snake", "snake toy", "soft toy"),
                    bodies=SEGS,
                    root_body=SEGS[MID],
                    kind="deformable",
                    manipulable=True,
                    regions=(
                        Region("middle", "the middle of the snake's body", SEGS[MID - 1 : MID + 2]),
                        Region("head", "the snake's head, with its eyes", SEGS[:2]),
                        Region("tail", "the snake's thin tail end", SEGS[-2:]),
                    ),
                    description="a soft, floppy plush toy snake with green and yellow bands and stripes along its back",
                    axisymmetric_bodies=SEGS[1:],  # the head carries its eyes
                ),
                BOWL_ENTRY,
            )
        )

    # -- layout ---------------------------------------------------------------------------------------
    def sample_layout(self, rng: np.random.Generator, seed: int) -> Layout:
        for _ in range(2000):
            bowl = np.array([rng.uniform(0.46, 0.7), rng.uniform(-0.28, 0.28)])
            mid = np.array([rng.uniform(*REACH_X_M), rng.uniform(*REACH_Y_M)])
            yaw = rng.uniform(-np.pi, np.pi)
            u = (np.arange(N_SEG - 1) + 0.5) / (N_SEG - 1)  # joint positions along the body, tail to head
            if rng.random() < 0.5:  # C: constant curvature, 50-130 degrees in all
                bends = np.full(N_SEG - 1, rng.choice([-1, 1]) * rng.uniform(0.07, 0.19))
            else:  # S: curvature changing sign along the body
                bends = rng.choice([-1, 1]) * rng.uniform(0.12, 0.26) * np.cos(np.pi * u + rng.uniform(-0.5, 0.5))
            bends = bends + rng.normal(0.0, 0.02, N_SEG - 1)
            xy, heading = planar_chain(mid, yaw, bends)
            d_bowl = np.linalg.norm(xy - bowl, axis=1)
            # Whole snake in reach; the open fingers (7 cm either side of the middle) clear of the rim; the
            # head far enough that its continuous wandering (<= 11 cm) never reaches the bowl.
            if (
                all(in_reach(p, 0.015) for p in xy)
                and d_bowl.min() > RIM_RADIUS_M + 0.08
                and d_bowl[MID] > RIM_RADIUS_M + 0.13
                and d_bowl[0] > RIM_RADIUS_M + 0.15
            ):
                z_mid = RADII_M[MID] + 0.001
                poses = {s: pose_xyz_yaw(xy[i, 0], xy[i, 1], z_mid, heading[i]) for i, s in enumerate(SEGS)}
                poses["bowl"] = pose_xyz_yaw(bowl[0], bowl[1], 0.0, 0.0)
                return Layout(seed, poses, {f"bend{j}": float(b) for j, b in enumerate(bends)})
        raise LayoutError(f"snake-placement: no valid layout for seed {seed}")

    def initial_joint_qpos(self, layout: Layout) -> dict[str, FloatArray]:
        """Ball-joint quaternions (w x y z) that curl the straight rest chain into the layout's curve."""
        out = {}
        for i, joint in JOINTS.items():
            R_parent = layout.poses[SEGS[parent(i)]][:3, :3]
            R = R_parent.T @ layout.poses[SEGS[i]][:3, :3]
            a = np.arctan2(R[1, 0], R[0, 0])  # a turn about the table normal only
            out[joint] = np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])
        return out

    # -- scene ----------------------------------------------------------------------------------------
    def scene(self, layout: Layout) -> SceneExtras:
        # Nest the two half-chains from their free ends inwards, then hang both under the root.
        head_side = tail_side = ""
        for i in range(MID):
            head_side = _segment_xml(i, head_side)
        for i in range(N_SEG - 1, MID, -1):
            tail_side = _segment_xml(i, tail_side)
        snake = _segment_xml(MID, head_side + tail_side, layout.poses[SEGS[MID]])
        bowl = container_xml(
            "bowl",
            layout.poses["bowl"],
            radius_m=BOWL_RADIUS_M,
            height_m=BOWL_HEIGHT_M,
            wall_m=BOWL_WALL_M,
            flare_rad=BOWL_FLARE_RAD,
            material="bowl_mat",
        )
        pw, pe = perturber_xml(SEGS[MID - BEND_ARM], SEGS[MID + BEND_ARM])
        assets = """
    <texture name="snake_green_tex" type="cube" file="snake_green.png" gridsize="3 4" gridlayout=".U..LFRB.D.."/>
    <texture name="snake_yellow_tex" type="cube" file="snake_yellow.png" gridsize="3 4" gridlayout=".U..LFRB.D.."/>
    <material name="snake_green" texture="snake_green_tex" specular="0.05"/>
    <material name="snake_yellow" texture="snake_yellow_tex" specular="0.05"/>
    <material name="bowl_mat" rgba="0.92 0.93 0.95 1" specular="0.4"/>"""
        defaults = '<default class="snake"><geom condim="3" friction="1.5 0.01 0.001"/></default>'
        return SceneExtras(
            assets=assets, defaults=defaults, worldbody=snake + bowl + pw, equality=pe, files=_texture_files()
        )

    # -- perturbation ---------------------------------------------------------------------------------
    def perturbation_body(self) -> str:
        return SEGS[MID - BEND_ARM]  # one of the two hands (see perturbation)

    def perturbation(self, setting: Setting, rng: np.random.Generator, layout: Layout) -> PerturbationPlan:
        """Two hands, on the segments three either side of the middle (9 cm from it), move and turn the
        snake about its middle as one and bend it there: they turn about the middle in opposite senses, so
        the body's curvature at the grasp changes by 2·bend. Single-change: dragged 5-20 cm, turned up to 90
        degrees and bent by 40-90 degrees either way. Continuous: a smooth seeded path with the bend
        oscillating (amplitude 30-60 degrees). Every point of 40 s of a continuous path is checked."""
        mid = layout.poses[SEGS[MID]][:2, 3]
        arms = [layout.poses[SEGS[i]][:2, 3] - mid for i in (MID - BEND_ARM, MID + BEND_ARM)]
        t = np.linspace(0.0, 40.0, 400)
        for _ in range(200):
            plan = PerturbationPlan.sample(setting, SEGS[MID - BEND_ARM], rng)
            bend = rng.uniform(*((0.35, 0.8) if setting == "single-change" else (0.25, 0.5))) * rng.choice((-1, 1))
            plan = replace(
                plan, second_body=SEGS[MID + BEND_ARM], bend_rad=float(bend), bend_period_s=float(rng.uniform(4, 7))
            )
            if setting == "single-change":
                shifts = [
                    _hand_shift(arm, plan.displacement_m, plan.yaw_rad, s * bend)
                    for arm, s in zip(arms, (1, -1), strict=True)
                ]
            else:
                # The body wanders around its start in every direction, so it does press on itself; only
                # reach and the bowl are checked here (each hand's worst reach at every sampled time).
                off, a = plan.path_offsets(t), plan.yaw_amplitude_rad
                shifts = [
                    _hand_shift(arm, d, y, s * plan.bend_rad)
                    for arm, s in zip(arms, (1, -1), strict=True)
                    for d in off
                    for y in (a, -a)
                ]
            if all(self._shift_clear(layout, d) for d in shifts):
                return plan
        raise LayoutError(f"{self.name}: no valid perturbation for seed {layout.seed}")

    def _shift_clear(self, layout: Layout, d_m: FloatArray) -> bool:
        """Every segment moved by up to ``d_m`` (as far as the head) stays in reach and out of the bowl."""
        bowl = layout.poses["bowl"][:2, 3]
        for s in SEGS:
            p = layout.poses[s][:2, 3]
            if not in_reach(p + d_m, -0.03) or _point_segment_dist(bowl, p, p + d_m) < RIM_RADIUS_M + 0.03:
                return False
        return True

    def perturbation_valid(self, layout: Layout, new_pos_world_m: FloatArray) -> bool:
        """The shift keeps the snake clear (see :meth:`_shift_clear`) and the head's straight path does not
        cross the body (dragging it over the snake itself would pile the chain up)."""
        head = layout.poses[HEAD][:2, 3]
        d = new_pos_world_m[:2] - head
        over_body = any(
            _point_segment_dist(layout.poses[SEGS[i]][:2, 3], head, head + d) < 2 * RADII_M[i] + 0.01
            for i in range(3, N_SEG)
        )
        return not over_body and self._shift_clear(layout, d)

    # -- referee --------------------------------------------------------------------------------------
    def check_success(self, state: TaskState) -> SuccessResult:
        c = state.pos("bowl")
        p = np.array([state.pos(s) for s in SEGS])
        wide = np.linalg.norm(p[:, :2] - c[:2], axis=1) > RIM_RADIUS_M
        high = p[:, 2] - c[2] > BOWL_HEIGHT_M
        inside = ~wide & ~high
        if inside.sum() < MIN_IN_BOWL:
            return SuccessResult(
                False,
                f"only {int(inside.sum())} of {N_SEG} snake segments are in the bowl "
                f"({int(wide.sum())} beyond its rim radius, {int((high & ~wide).sum())} above its rim)",
                "on the rim" if (high & ~wide).any() else "placement off",
            )
        if not inside[MID]:
            return SuccessResult(False, "the snake's middle is not in the bowl", "placement off")
        if state.in_contact(SEGS, ("finger_left_body", "finger_right_body", "gripper")):
            return SuccessResult(False, "the snake is still touching the gripper", "not released")
        v = max(state.speed(s) for s in SEGS)
        if v > 0.05:
            return SuccessResult(False, f"the snake is still moving ({100 * v:.0f} cm/s)", "still moving")
        return SuccessResult(True, f"{int(inside.sum())} of {N_SEG} snake segments rest in the bowl")

    # -- oracle ---------------------------------------------------------------------------------------
    def oracle_grasp(self, state: TaskState) -> FloatArray:
        """Top-down pinch of the middle segment, closing across it in the table plane, pads 3 mm above
        the segment's underside (the pad is 38 mm long: its centre 19 mm above its lower edge)."""
        T = state.T_world(SEGS[MID])
        axis = T[:3, 0].copy()
        axis[2] = 0.0
        axis /= max(float(np.linalg.norm(axis)), 1e-9)
        y = np.array([-axis[1], axis[0], 0.0])  # across the segment
        z = np.array([0.0, 0.0, -1.0])
        p = T[:3, 3].copy()
        p[2] = max(p[2] - RADII_M[MID], 0.0) + 0.003 + 0.019
        return nearest_symmetric(make_T(np.stack([np.cross(y, z), y, z], axis=1), p), state.T_world("gripper"))

    def oracle_place(self, state: TaskState, T_world_tcp: FloatArray, T_tcp_object: FloatArray) -> FloatArray:
        """Carry the snake in high (both 20 cm halves dangle below the TCP and must clear the rim), then,
        once over the bowl, lower the middle close to the floor so the halves pile up before the release."""
        c = state.pos("bowl")
        mid = (T_world_tcp @ T_tcp_object)[:3, 3]
        over = np.linalg.norm(mid[:2] - c[:2]) < 0.03
        z = c[2] + (RELEASE_Z_M if over else CARRY_Z_M)
        return drop_above(np.array([c[0], c[1], z]), T_world_tcp, T_tcp_object)


def _hand_shift(
    arm_m: FloatArray, offset_m: FloatArray | tuple[float, float], yaw_rad: float, bend_rad: float
) -> FloatArray:
    """(2,) how far a hand at ``arm_m`` from the middle moves when the snake is shifted by ``offset_m`` and
    turned about the middle by ``yaw_rad + bend_rad``."""
    c, s = np.cos(yaw_rad + bend_rad), np.sin(yaw_rad + bend_rad)
    return np.array([c * arm_m[0] - s * arm_m[1], s * arm_m[0] + c * arm_m[1]]) - arm_m + np.asarray(offset_m)
