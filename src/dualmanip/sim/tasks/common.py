"""Pieces shared by the task files: containers, poses, layout sampling, grasp symmetry."""

from __future__ import annotations

import numpy as np

from dualmanip.errors import DualManipError
from dualmanip.geometry import make_T, yaw_matrix
from dualmanip.scene import ObjectEntry, Region
from dualmanip.types import FloatArray

# Where objects may be laid out: in front of the robot, well inside reach and the fixed camera's view.
REACH_X_M = (0.38, 0.78)
REACH_Y_M = (-0.38, 0.38)


# The flared bowl's catalogue entry (the snake's task and every user object's bowl task).
BOWL_ENTRY = ObjectEntry(
    name="bowl",
    aliases=("dish", "basin", "container"),
    bodies=("bowl",),
    root_body="bowl",
    kind="fixture",
    manipulable=False,
    regions=(Region("opening", "the open top of the bowl", ("bowl",)),),
    description="a wide white bowl with flared walls",
)


class LayoutError(DualManipError):
    """A seed could not produce a valid layout within the retry budget."""


def pose_xyz_yaw(x: float, y: float, z: float, yaw_rad: float) -> FloatArray:
    return make_T(yaw_matrix(yaw_rad), np.array([x, y, z]))


def quat_attr(T: FloatArray) -> str:
    """MJCF ``quat`` (w x y z) of a transform's rotation."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return f"{w:.8g} {x:.8g} {y:.8g} {z:.8g}"


def pos_attr(T: FloatArray) -> str:
    return " ".join(f"{v:.6g}" for v in T[:3, 3])


def in_reach(xy: FloatArray, margin_m: float = 0.0) -> bool:
    return bool(
        REACH_X_M[0] + margin_m <= xy[0] <= REACH_X_M[1] - margin_m
        and REACH_Y_M[0] + margin_m <= xy[1] <= REACH_Y_M[1] - margin_m
    )


def sample_separated(
    rng: np.random.Generator, n: int, min_dist_m: float | list[list[float]], *, margin_m: float = 0.0, tries: int = 500
) -> list[FloatArray]:
    """``n`` xy positions in reach, pairwise at least ``min_dist_m`` apart (a matrix allows per-pair gaps)."""
    gap = np.full((n, n), min_dist_m) if np.isscalar(min_dist_m) else np.asarray(min_dist_m)
    for _ in range(tries):
        pts = [
            np.array(
                [
                    rng.uniform(REACH_X_M[0] + margin_m, REACH_X_M[1] - margin_m),
                    rng.uniform(REACH_Y_M[0] + margin_m, REACH_Y_M[1] - margin_m),
                ]
            )
            for _ in range(n)
        ]
        if all(np.linalg.norm(pts[i] - pts[j]) >= gap[i, j] for i in range(n) for j in range(i + 1, n)):
            return pts
    raise LayoutError(f"no layout of {n} objects {min_dist_m} m apart after {tries} tries")


def container_xml(
    name: str,
    T_world: FloatArray,
    *,
    radius_m: float,
    height_m: float,
    wall_m: float = 0.006,
    segments: int = 24,
    flare_rad: float = 0.0,
    rgba: str = "0.2 0.4 0.8 1",
    material: str | None = None,
) -> str:
    """A static round container (bowl: ``flare_rad`` > 0 tilts the walls outward; bucket: 0)."""
    mat = f'material="{material}"' if material else f'rgba="{rgba}"'
    seg_half = np.pi * radius_m / segments * 1.15
    wall_half = height_m / 2 / np.cos(flare_rad)
    parts = [
        f'<geom name="{name}_bottom" type="cylinder" pos="0 0 {wall_m / 2:.5g}" size="{radius_m:.5g} {wall_m / 2:.5g}" {mat}/>'
    ]
    for k in range(segments):
        a = 2 * np.pi * k / segments
        r = radius_m + np.sin(flare_rad) * height_m / 2
        # Wall box: x radial (thin), y tangential, z up; tilted outward about the tangent by flare_rad.
        from scipy.spatial.transform import Rotation

        R = Rotation.from_euler("zy", [a, -flare_rad]).as_matrix()
        T = make_T(R, np.array([r * np.cos(a), r * np.sin(a), height_m / 2]))
        parts.append(
            f'<geom name="{name}_wall{k}" type="box" pos="{pos_attr(T)}" quat="{quat_attr(T)}" '
            f'size="{wall_m / 2:.5g} {seg_half:.5g} {wall_half:.5g}" {mat}/>'
        )
    return f'<body name="{name}" pos="{pos_attr(T_world)}" quat="{quat_attr(T_world)}">{"".join(parts)}</body>'


def down_grasp_in_body(offset_body_m: FloatArray, closing_axis_body: FloatArray) -> FloatArray:
    """``T_body_grasp`` of a top-down grasp (approach along the body's -z) closing along a body axis."""
    z = np.array([0.0, 0.0, -1.0])
    y = np.asarray(closing_axis_body, float)
    y = y - (y @ z) * z
    y /= np.linalg.norm(y)
    return make_T(np.stack([np.cross(y, z), y, z], axis=1), np.asarray(offset_body_m, float))


def nearest_symmetric(T_world_grasp: FloatArray, T_world_ref: FloatArray) -> FloatArray:
    """A parallel-jaw grasp equals itself turned 180 degrees about the approach: pick the twin nearer to
    ``T_world_ref`` (usually the current TCP) so the wrist does not spin half a turn."""
    flip = np.diag([-1.0, -1.0, 1.0])
    T_alt = T_world_grasp.copy()
    T_alt[:3, :3] = T_world_grasp[:3, :3] @ flip
    d0 = np.trace(T_world_ref[:3, :3].T @ T_world_grasp[:3, :3])
    d1 = np.trace(T_world_ref[:3, :3].T @ T_alt[:3, :3])
    return T_alt if d1 > d0 else T_world_grasp


def level_grasp(T_world_grasp: FloatArray) -> FloatArray:
    """Force the approach straight down while keeping the closing axis' heading (for tilted objects)."""
    y = T_world_grasp[:3, 1].copy()
    y[2] = 0.0
    if np.linalg.norm(y) < 1e-6:
        y = np.array([0.0, 1.0, 0.0])
    y /= np.linalg.norm(y)
    z = np.array([0.0, 0.0, -1.0])
    return make_T(np.stack([np.cross(y, z), y, z], axis=1), T_world_grasp[:3, 3])


def drop_above(target_object_world_m: FloatArray, T_world_tcp: FloatArray, T_tcp_object: FloatArray) -> FloatArray:
    """Release pose that puts the held object's origin at ``target_object_world_m`` with the TCP
    pointing straight down (heading kept)."""
    T = level_grasp(T_world_tcp)
    obj_now = (T @ T_tcp_object)[:3, 3]
    T[:3, 3] += np.asarray(target_object_world_m, float) - obj_now
    return T
