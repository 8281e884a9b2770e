"""Active perception for precision stages: look closer at the target region, show the held object to a camera.

Both are method side — they move the arm and read camera frames and proprioception, nothing else:

* :func:`look_closer`, before the grasp: the wrist camera straight above the target region (a slot, a
  seat), its stereo baseline across the region's long axis and slanted a little (see :func:`look_pose`),
  then the region is grounded again from that close view alone;
* :func:`inspect_in_hand`, after the lift: the held object carried in front of the fixed camera and turned
  to several headings (see :func:`inspection_poses`); every view is segmented as it arrives and the views
  fuse in the gripper's frame (:func:`~dualmanip.semantic.anchors.gather_in_hand`), so the in-hand estimate
  sees the object's front, back and ends instead of one far, half-occluded side.
"""

from __future__ import annotations

import contextlib
from collections.abc import Generator, Iterable
from dataclasses import dataclass

import numpy as np

from dualmanip.geometry import invert_T, make_T
from dualmanip.robot.io import RobotCommand
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.robot.mjcf import WRIST_CAMERA
from dualmanip.robot.motion import CartesianServo
from dualmanip.semantic.anchors import InHandView, capture_view, estimate_in_hand
from dualmanip.semantic.grounding import Grounding, GroundingError, ground
from dualmanip.semantic.plan import Stage
from dualmanip.semantic.segmentation import Segmenter, prompt_for
from dualmanip.types import FloatArray, Observation


@dataclass(frozen=True)
class PerceptionConfig:
    hold_s: float = 0.5  # hold still before looking (a frame comes every camera period)
    move_s: float = 4.0  # give up a viewpoint the arm has not reached in this time
    look_height_m: float = 0.36  # wrist camera above the target region (0: no look)
    look_slant_deg: float = 10.0
    inspect_aim_world_m: tuple[float, float, float] = (0.5, 0.0, 0.3)  # look from the camera towards here …
    inspect_distances_m: tuple[float, float, float] = (0.55, 0.95, 0.05)  # … at the nearest reachable of these
    inspect_yaws_deg: tuple[float, ...] = (-35.0, 35.0, 145.0, -145.0)


def wants_inspection(stage: Stage, passive: tuple[Grounding, ...], kind: str) -> bool:
    """Precision stages (an insertion, a placement onto a shallow seat) of a rigid object get a close look
    at the target before the grasp and an in-hand inspection before the release."""
    from dualmanip.semantic.constraint_generation import CONTAINER_DEPTH_M

    if kind == "deformable":
        return False
    shallow = bool(passive) and passive[0].top_z_m - passive[0].base_z_m < CONTAINER_DEPTH_M
    return stage.action == "insert" or (stage.action == "place" and shallow)


def ground_passives(
    stage: Stage, obs: Observation, seg: Segmenter, cameras: tuple[str, ...] | None = None
) -> tuple[Grounding, ...]:
    """Ground every passive region of ``stage`` in ``obs`` (only the named ``cameras``, if given)."""
    frames = {n: f for n, f in obs.frames.items() if cameras is None or n in cameras}
    return tuple(ground(frames, seg, prompt_for(ref), description=ref.description) for ref in stage.passive)


def inspection_poses(
    T_world_cam: FloatArray,
    c_tcp_m: FloatArray,
    kin: ArmKinematics,
    q_now: FloatArray,
    *,
    aim_world_m: FloatArray,
    distances_m: Iterable[float],
    yaws_deg: Iterable[float],
    min_joint_margin_rad: float = 0.02,
) -> list[FloatArray]:
    """TCP poses (pointing down) that hold the object's centre ``c_tcp_m`` (TCP frame) on the ray from the
    camera towards ``aim_world_m``, at the nearest of ``distances_m`` where the arm reaches every heading with
    its joints ``min_joint_margin_rad`` clear of their limits, turned
    about the vertical by ``yaws_deg`` from facing the camera with the closing axis; ordered by the wrist
    joint so that going through them never winds it past its limit."""
    cam = T_world_cam[:3, 3]
    ray = np.asarray(aim_world_m, float) - cam
    ray /= np.linalg.norm(ray)
    toward = -ray.copy()
    toward[2] = 0.0
    toward /= np.linalg.norm(toward)
    z = np.array([0.0, 0.0, -1.0])
    for d in distances_m:
        p = cam + d * ray
        poses, q7 = [], []
        for yaw in yaws_deg:
            c, s_ = np.cos(np.deg2rad(yaw)), np.sin(np.deg2rad(yaw))
            y = np.array([c * toward[0] - s_ * toward[1], s_ * toward[0] + c * toward[1], 0.0])
            R = np.stack([np.cross(y, z), y, z], axis=1)
            T = make_T(R, p - R @ c_tcp_m)
            ik = kin.solve(T, q_now)
            margin = float(np.min(np.minimum(ik.q_rad - kin.q_lower, kin.q_upper - ik.q_rad)))
            if not ik.reachable or margin < min_joint_margin_rad:
                break
            poses.append(T)
            q7.append(float(ik.q_rad[-1]))
        else:
            order = np.argsort(q7)
            if abs(q7[order[-1]] - q_now[-1]) < abs(q7[order[0]] - q_now[-1]):
                order = order[::-1]  # start at the end nearer the wrist's current angle
            return [poses[i] for i in order]
    return []


def look_pose(
    T_tcp_cam: FloatArray, g: Grounding, height_m: float, T_world_cam_now: FloatArray, slant_deg: float
) -> FloatArray:
    """``T_world_tcp`` that puts the camera ``height_m`` straight above the region, looking down, with its
    x axis (the stereo baseline) across the region's long axis, turned ``slant_deg`` off it.

    Across, because the depth shadows tall parts cast along the baseline then fall beside the region
    instead of over its ends; slanted, so that the region's long edges cross many pixel columns and the
    across-the-edge position, quantised to a pixel in each row, averages to a fraction of one."""
    z = np.array([0.0, 0.0, -1.0])
    a = np.arctan2(g.axes_world[1, 0], g.axes_world[0, 0]) + np.pi / 2 + np.deg2rad(slant_deg)
    x = np.array([np.cos(a), np.sin(a), 0.0])
    if x @ T_world_cam_now[:3, 0] < 0:
        x = -x
    centre = g.point_world_m + np.array([0.0, 0.0, height_m])
    return make_T(np.stack([x, np.cross(z, x), z], axis=1), centre) @ invert_T(T_tcp_cam)


Steps = Generator[RobotCommand, Observation, object]  # yields commands, is sent each next observation


def servo_steps(
    q: FloatArray, T: FloatArray, kin: ArmKinematics, timeout_s: float, width_m: float, dt_s: float, time_s: float
) -> Generator[RobotCommand, Observation, tuple[FloatArray, bool, float]]:
    """Cartesian servo towards ``T`` for at most ``timeout_s`` of simulated time from ``time_s``; returns the
    joint command it ended at, whether it converged (2 mm, 1 deg) and the simulated time it ended at."""
    servo = CartesianServo(kin)
    t_end = time_s + timeout_s
    t = time_s
    while t < t_end:
        q, pe, re = servo.step(q, T, dt_s)
        obs = yield RobotCommand(q.copy(), width_m)
        t = obs.time_s
        if pe < 0.002 and re < np.deg2rad(1.0):
            return q, True, t
    return q, False, t


def _hold_steps(
    q: FloatArray, width_m: float, hold_s: float, dt_s: float
) -> Generator[RobotCommand, Observation, Observation | None]:
    obs = None
    for _ in range(max(1, int(hold_s / dt_s))):  # hold_s / dt_s ticks, as the env-driven version did
        obs = yield RobotCommand(q.copy(), width_m)
    return obs


def look_closer_steps(
    obs: Observation,
    stage: Stage,
    passive: tuple[Grounding, ...],
    seg: Segmenter,
    kin: ArmKinematics,
    config: PerceptionConfig,
    dt_s: float,
) -> Generator[RobotCommand, Observation, tuple[Grounding, ...]]:
    """Before a precision stage, look at the target region with the wrist camera from close above, ground it
    again from that view, and come back (method side: the camera's mounting on the gripper is calibration).
    Returns the passive groundings (unchanged when the look was not possible)."""
    if WRIST_CAMERA not in obs.frames or obs.proprio is None or not passive:
        return passive
    T_tcp_cam = invert_T(obs.proprio.T_world_tcp) @ obs.frames[WRIST_CAMERA].T_world_cam
    open_m = obs.proprio.gripper_width_m
    q0 = obs.proprio.q_rad.copy()
    T_back = obs.proprio.T_world_tcp
    T = look_pose(
        T_tcp_cam, passive[0], config.look_height_m, obs.frames[WRIST_CAMERA].T_world_cam, config.look_slant_deg
    )
    if not kin.solve(T, q0).reachable:
        return passive
    q, ok, t = yield from servo_steps(q0, T, kin, config.move_s, open_m, dt_s, obs.time_s)
    out = passive
    if ok:
        seen = yield from _hold_steps(q, open_m, config.hold_s, dt_s)
        assert seen is not None
        t = seen.time_s
        # The close view alone: the far one, which the arm now half hides, would only add bias.
        with contextlib.suppress(GroundingError):
            out = (ground_passives(stage, seen, seg, cameras=(WRIST_CAMERA,))[0], *passive[1:])
    yield from servo_steps(q, T_back, kin, config.move_s, open_m, dt_s, t)  # back where the pick expects it
    return out


def inspect_in_hand_steps(
    obs: Observation,
    views: list[InHandView],
    seg: Segmenter,
    prompts: list[str],
    q_cmd: FloatArray | None,
    kin: ArmKinematics,
    config: PerceptionConfig,
    dt_s: float,
) -> Generator[RobotCommand, Observation, tuple[list[InHandView], FloatArray | None]]:
    """Show the held object to the fixed camera from several headings, then return to the first view's pose
    (method side: cameras + proprio). Returns every view and the joint command the arm ends at."""
    cams = [f for n, f in obs.frames.items() if n != WRIST_CAMERA]
    if not cams or q_cmd is None:
        return views, q_cmd
    try:
        coarse = estimate_in_hand(views, prompts[0])
    except GroundingError:
        return views, q_cmd
    c_tcp = coarse.T_tcp_object[:3, 3]
    out = list(views)
    q = q_cmd.copy()
    poses = inspection_poses(
        cams[0].T_world_cam,
        c_tcp,
        kin,
        q,
        aim_world_m=np.asarray(config.inspect_aim_world_m),
        distances_m=np.arange(*config.inspect_distances_m),
        yaws_deg=config.inspect_yaws_deg,
    )
    t = obs.time_s
    for T in poses:
        q, converged, t = yield from servo_steps(q, T, kin, config.move_s, 0.0, dt_s, t)
        if not converged:
            continue
        seen = yield from _hold_steps(q, 0.0, config.hold_s, dt_s)
        assert seen is not None and seen.proprio is not None
        t = seen.time_s
        out.append(capture_view(seen.frames, seen.proprio.T_world_tcp, seg, prompts))
    # Back to the lift pose: the placement then starts from the posture the pick left, not from a turned wrist.
    q, _, _ = yield from servo_steps(q, views[0].T_world_tcp, kin, config.move_s, 0.0, dt_s, t)
    return out, q
