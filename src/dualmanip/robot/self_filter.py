"""The robot's own points in a cloud, from the robot's own model at its measured joint angles.

Every robot filters itself out of its depth clouds before it reasons about the scene; this one poses the
robot's collision shapes (boxes, capsules, cylinders of :func:`~dualmanip.robot.mjcf.robot_model_xml`) at
the measured arm joints and gripper width and drops the points within ``margin_m`` of any of them. It needs
no simulator state — only proprioception — so a real cell filters itself the same way.
"""

from __future__ import annotations

import mujoco
import numpy as np

from dualmanip.geometry import geom_sdf
from dualmanip.robot import mjcf
from dualmanip.types import FloatArray, Proprioception


class SelfFilter:
    """``on_robot(points, proprio)``: (N,) True for the points on (or within ``margin_m`` of) the robot."""

    def __init__(self, model: mujoco.MjModel | None = None, *, margin_m: float = 0.005) -> None:
        self.model = model if model is not None else mujoco.MjModel.from_xml_string(mjcf.robot_model_xml())
        self.data = mujoco.MjData(self.model)
        self.margin_m = margin_m
        m = self.model
        self._q_adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in mjcf.ARM_JOINTS])
        self._finger_adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in mjcf.FINGER_JOINTS])
        shapes = (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER)
        self._geoms = [g for g in range(m.ngeom) if int(m.geom_type[g]) in shapes]
        # A bounding sphere per geom: points outside it are skipped without the exact distance.
        self._reach_m = np.array([float(m.geom_rbound[g]) + margin_m for g in self._geoms])

    def pose(self, proprio: Proprioception) -> None:
        self.data.qpos[self._q_adr] = proprio.q_rad
        self.data.qpos[self._finger_adr] = proprio.gripper_width_m / 2.0
        mujoco.mj_kinematics(self.model, self.data)

    def on_robot(self, points_world_m: FloatArray, proprio: Proprioception) -> np.ndarray:
        """(N,) bool for (N, 3) world points (the robot's base frame is the world's)."""
        pts = np.asarray(points_world_m, float)
        out = np.zeros(len(pts), bool)
        if not len(pts):
            return out
        self.pose(proprio)
        m, d = self.model, self.data
        for g, reach in zip(self._geoms, self._reach_m, strict=True):
            near = np.flatnonzero(np.sum((pts - d.geom_xpos[g]) ** 2, axis=1) < reach**2)
            if not len(near):
                continue
            local = (pts[near] - d.geom_xpos[g]) @ d.geom_xmat[g].reshape(3, 3)
            out[near[geom_sdf(int(m.geom_type[g]), m.geom_size[g], local) < self.margin_m]] = True
        return out
