"""The simulated cell's own calibration file: what a real cell measures, read off the simulator."""

from __future__ import annotations

import numpy as np

from dualmanip.calibration import CameraCalibration, CellCalibration
from dualmanip.robot.mjcf import TCP_SITE
from dualmanip.sim.cameras import camera_pose
from dualmanip.sim.env import TaskEnv

# The reach of the arm over the table (the robot base at the origin, the table top at z = 0).
WORKSPACE_MIN_M = (0.15, -0.75, -0.02)
WORKSPACE_MAX_M = (1.05, 0.75, 0.9)


def sim_calibration(env: TaskEnv) -> CellCalibration:
    """The cell of ``env`` (reset, rendering): each camera's intrinsics and mount (the wrist camera's pose
    in the TCP frame; the fixed camera's in the world), the robot's base pose and the workspace."""
    import mujoco

    if env.sim is None or env.rig is None:
        raise RuntimeError("reset the environment (with rendering) before reading its calibration")
    model, data = env.sim.model, env.sim.data
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TCP_SITE)
    T_world_tcp = np.eye(4)
    T_world_tcp[:3, :3] = data.site_xmat[site].reshape(3, 3)
    T_world_tcp[:3, 3] = data.site_xpos[site]
    cams = {}
    for name, k in env.rig.intrinsics.items():
        T_world_cam = camera_pose(model, data, name)
        body = model.body(model.cam_bodyid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)])
        on_hand = body.name != "world"
        cams[name] = CameraCalibration(
            name=name,
            topic=f"/{name}",
            intrinsics=k,
            distortion_model="plumb_bob",
            distortion=(0.0, 0.0, 0.0, 0.0, 0.0),
            T_tcp_cam=np.linalg.inv(T_world_tcp) @ T_world_cam if on_hand else None,
            T_world_cam_fixed=None if on_hand else T_world_cam,
        )
    return CellCalibration(
        "iiwa14-2f140", np.eye(4), np.asarray(WORKSPACE_MIN_M, float), np.asarray(WORKSPACE_MAX_M, float), cams
    )
