"""Training data for the correspondence network, rendered in the simulator with exact labels.

For one object (the active object of a task) we render ``frames`` scenes; each gives one observation per
camera (the paper's budget: 100 RGB-D observations per object per camera). Between frames the object is
re-posed and re-shaped (random heading and position; random joint angles for articulated and deformable
objects, then a short physics settle so it rests on the table) and the arm is moved to random poses above
it (occlusion, wrist-camera viewpoints). For every object pixel we keep the noisy observed point (the
network's input), the noise-free point's *material coordinate* (the label: exact, from
:class:`~dualmanip.sim.material.MaterialMap`), the pixel, the object mask and where the template's
keypoints project. Labels are simulator truth: they train and score the network, they never reach a
method at run time.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, cast

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from dualmanip.cell import CAMERAS
from dualmanip.errors import ConfigError
from dualmanip.geometric.template import Template, farthest_point_indices
from dualmanip.geometry import transform_points
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.sim.cameras import CameraRig
from dualmanip.sim.depth_noise import StereoDepthNoise
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.material import MaterialMap, template_from_material
from dualmanip.sim.tasks.common import REACH_X_M, REACH_Y_M, pose_xyz_yaw


@dataclass(frozen=True)
class DatasetConfig:
    frames: int = 100
    frames_per_layout: int = 10
    width_px: int = 320
    height_px: int = 240
    keypoints: int = 8
    seed: int = 0
    joint_scale: float = 1.0  # how far joints are randomised (fraction of their range / of 0.5 rad)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def object_of_task(task: str) -> str:
    from dualmanip.sim.tasks.registry import get_task

    return get_task(task).active_object


def _randomise(
    env: TaskEnv, mat: MaterialMap, rng: np.random.Generator, cfg: DatasetConfig, kin: ArmKinematics
) -> None:
    assert env.sim is not None  # called after env.reset()
    m, d = env.sim.model, env.sim.data
    # Arm: a random top-down pose above the table (occludes sometimes, moves the wrist camera).
    for _ in range(10):
        T = pose_xyz_yaw(
            rng.uniform(*REACH_X_M), rng.uniform(*REACH_Y_M), rng.uniform(0.25, 0.5), rng.uniform(-np.pi, np.pi)
        )
        T[:3, :3] = T[:3, :3] @ np.diag([-1.0, 1.0, -1.0])
        res = kin.solve(T, kin.q_rest, rng=rng)
        if res.reachable:
            d.qpos[env.io.q_adr] = res.q_rad
            d.ctrl[env.io.arm_act] = res.q_rad
            break
    for b in mat.body_ids:
        for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
            a, jt = m.jnt_qposadr[j], m.jnt_type[j]
            if jt == mujoco.mjtJoint.mjJNT_FREE:
                d.qpos[a : a + 3] = [
                    rng.uniform(REACH_X_M[0] + 0.05, REACH_X_M[1] - 0.05),
                    rng.uniform(-0.25, 0.25),
                    d.qpos[a + 2] + 0.01,
                ]
                q = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)) * Rotation.from_quat(
                    d.qpos[a + 3 : a + 7], scalar_first=True
                )
                d.qpos[a + 3 : a + 7] = q.as_quat(scalar_first=True)
                d.qvel[m.jnt_dofadr[j] : m.jnt_dofadr[j] + 6] = 0
            elif jt == mujoco.mjtJoint.mjJNT_BALL:
                d.qpos[a : a + 4] = Rotation.from_rotvec(
                    rng.normal(0, 0.3 * cfg.joint_scale, 3) * [0.3, 0.3, 1.0]
                ).as_quat(scalar_first=True)
            elif jt in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-0.5, 0.5)
                d.qpos[a] = rng.uniform(lo, hi) * 0.8 * cfg.joint_scale
    # Hidden actuators of the object (e.g. a posable toy's joints) hold the new pose.
    for i in range(m.nu):
        if m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT and m.jnt_bodyid[m.actuator_trnid[i, 0]] in set(
            mat.body_ids
        ):
            d.ctrl[i] = d.qpos[m.jnt_qposadr[m.actuator_trnid[i, 0]]]
    mujoco.mj_forward(m, d)
    mujoco.mj_step(m, d, nstep=150)  # settle 0.3 s: rest on the table, resolve interpenetration


def generate(task: str, cfg: DatasetConfig = DatasetConfig(), progress: object | None = None) -> dict[str, np.ndarray]:
    """Render the dataset for ``task``'s active object. ``progress(i, n)`` is called per frame."""
    env = TaskEnv(task, "static", EnvConfig(render=False))
    env.reset(cfg.seed)
    assert env.sim is not None  # reset() built it
    obj = env.task.catalogue().get(env.task.active_object)
    mat = MaterialMap(env.sim.model, obj)
    template = template_from_material(mat, seed=cfg.seed)
    kp_idx = farthest_point_indices(template.points_m, cfg.keypoints)
    noise = StereoDepthNoise()
    rng = np.random.default_rng([cfg.seed, 99])
    out: dict[str, list[np.ndarray]] = {
        k: [] for k in ("pts", "Z", "uv", "cam", "frame", "mask", "K", "T_world_cam", "kp_uv")
    }
    rig = None
    n_layouts = int(np.ceil(cfg.frames / cfg.frames_per_layout))
    frame = 0
    for layout in range(n_layouts):
        env.reset(cfg.seed * 10_000 + layout)
        mat = MaterialMap(env.sim.model, obj)
        kin = ArmKinematics(env.sim.model)
        if rig is not None:
            rig.close()
        rig = CameraRig(env.sim.model, width_px=cfg.width_px, height_px=cfg.height_px, shadows=False)
        for _ in range(min(cfg.frames_per_layout, cfg.frames - frame)):
            _randomise(env, mat, rng, cfg, kin)
            kp_world = mat.rest_to_world(env.sim.data, template.points_m[kp_idx], template.geom_ids[kp_idx])
            for ci, cam in enumerate(CAMERAS):
                f = rig.render(env.sim.data, cam, rgb=False)
                ids = f.segmentation
                assert ids is not None  # the rig's own frames carry geom ids
                obj_mask = mat.is_object(ids)
                noisy = noise.apply(f.depth_m, f.intrinsics.fx, rng)
                valid = obj_mask & (f.depth_m > 0) & (noisy > 0)
                v, u = np.nonzero(valid)
                rays = np.stack(
                    [
                        (u - f.intrinsics.cx) / f.intrinsics.fx,
                        (v - f.intrinsics.cy) / f.intrinsics.fy,
                        np.ones_like(u, float),
                    ],
                    1,
                )
                clean = transform_points(f.T_world_cam, rays * f.depth_m[v, u, None])
                noisy_pts = transform_points(f.T_world_cam, rays * noisy[v, u, None])
                Z = mat.material_coords(env.sim.data, clean, ids[v, u])
                out["pts"].append(noisy_pts.astype(np.float32))
                out["Z"].append(Z.astype(np.float32))
                out["uv"].append(np.stack([u, v], 1).astype(np.float32))
                out["cam"].append(np.full(len(u), ci, np.int8))
                out["frame"].append(np.full(len(u), frame, np.int32))
                out["mask"].append(np.packbits(obj_mask)[None])
                out["K"].append(f.intrinsics.K[None])
                out["T_world_cam"].append(f.T_world_cam[None])
                out["kp_uv"].append(_project_visible(kp_world, f)[None])
            frame += 1
            if callable(progress):
                progress(frame, cfg.frames)
    if rig is not None:
        rig.close()
    env.close()
    arrays = {k: np.concatenate(v) for k, v in out.items()}
    arrays.update({f"template_{k}": v for k, v in template.to_arrays().items()})
    arrays["kp_idx"] = kp_idx
    arrays["image_hw"] = np.array([cfg.height_px, cfg.width_px])
    arrays["object"] = np.array(obj.name)
    return arrays


def _project_visible(points_world: np.ndarray, f: object) -> np.ndarray:
    """Pixels of world points in a frame, NaN where behind something or outside the image."""
    from dualmanip.geometry import invert_T
    from dualmanip.types import CameraFrame

    assert isinstance(f, CameraFrame)
    pc = transform_points(invert_T(f.T_world_cam), points_world)
    uv = (pc @ f.intrinsics.K.T)[:, :2] / np.maximum(pc[:, 2:3], 1e-6)
    out = np.full((len(points_world), 2), np.nan, np.float32)
    h, w = f.depth_m.shape
    for i, ((u, v), z) in enumerate(zip(uv, pc[:, 2], strict=True)):
        ui, vi = int(round(u)), int(round(v))
        if 0 <= ui < w and 0 <= vi < h and z > 0 and abs(f.depth_m[vi, ui] - z) < 0.006:
            out[i] = (u, v)
    return out


def save(arrays: dict[str, np.ndarray], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **cast(dict[str, Any], arrays))  # the stub's allow_pickle: bool swallows **dict
    tmp.replace(path)
    return path


def load(path: Path) -> dict[str, np.ndarray]:
    if not path.exists():
        raise ConfigError(f"no dataset at {path}: generate it with `dualmanip train --object …` (it renders one)")
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def template_of(arrays: dict[str, np.ndarray]) -> Template:
    t = {k[len("template_") :]: v for k, v in arrays.items() if k.startswith("template_")}
    return Template.from_arrays(str(arrays["object"]), t)
