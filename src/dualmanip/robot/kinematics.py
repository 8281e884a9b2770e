"""Forward and inverse kinematics of the arm's TCP on MuJoCo's own model.

IK is damped least squares (Levenberg–Marquardt) on MuJoCo's site Jacobian, with joint limits enforced
by clamping, a weak pull toward a rest posture in the Jacobian's null space, and restarts from
random postures when a solve stalls. Everything runs on a private ``MjData`` so solving never disturbs
the simulation.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from dualmanip.errors import InvalidInputError, WorkspaceError, require_finite
from dualmanip.geometry import make_T, rotation_angle_rad
from dualmanip.robot import mjcf as robot_mjcf
from dualmanip.robot.spec import IIWA14, ROBOTIQ_2F140
from dualmanip.types import FloatArray


def rotation_vector(R: FloatArray) -> FloatArray:
    """Axis * angle (rad) of a rotation matrix, angle in [0, pi]: scipy's ``as_rotvec`` convention, through
    MuJoCo's quaternion routines (50x faster per call than scipy's; this is the IK's inner loop)."""
    quat, vec = np.empty(4), np.empty(3)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R, dtype=float).reshape(-1))
    mujoco.mju_quat2Vel(vec, quat, 1.0)
    return vec


@dataclass(frozen=True)
class IKResult:
    """Outcome of an IK solve. ``reachable`` means within the requested tolerances and joint limits."""

    q_rad: FloatArray
    reachable: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    restarts: int


@dataclass(frozen=True)
class IKConfig:
    position_tol_m: float = 2e-4
    rotation_tol_rad: float = np.deg2rad(0.1)
    max_iterations: int = 150
    max_restarts: int = 8
    damping: float = 1e-2
    max_step_rad: float = 0.3
    rotation_weight_m: float = 0.3  # metres of position error "worth" one radian of rotation error
    null_space_gain: float = 0.05


@dataclass(frozen=True)
class Workspace:
    """Where TCP targets may be commanded: above the table and inside the arm's reach."""

    min_z_m: float = 0.0
    max_radius_m: float = IIWA14.reach_m - IIWA14.j6_to_flange_m + ROBOTIQ_2F140.tcp_offset_m + IIWA14.j6_to_flange_m
    shoulder_world_m: tuple[float, float, float] = (0.0, 0.0, IIWA14.base_to_j2_m)

    def check(self, T_world_tcp: FloatArray) -> None:
        """Raise :class:`WorkspaceError` (or :class:`InvalidInputError` for NaN/malformed poses)."""
        check_pose(T_world_tcp, "TCP target")
        p = T_world_tcp[:3, 3]
        if p[2] < self.min_z_m:
            raise WorkspaceError(f"TCP target z={p[2]:.3f} m is below the table top (z >= {self.min_z_m} m).")
        r = float(np.linalg.norm(p - np.asarray(self.shoulder_world_m)))
        if r > self.max_radius_m:
            raise WorkspaceError(
                f"TCP target {np.round(p, 3).tolist()} is {r:.3f} m from the shoulder; the arm reaches "
                f"{self.max_radius_m:.3f} m. Move the target closer to the robot."
            )


def check_pose(T: FloatArray, name: str = "pose") -> None:
    """A 4x4 finite rigid transform, else :class:`InvalidInputError`."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise InvalidInputError(f"{name} must be a 4x4 transform, got shape {T.shape}.")
    require_finite(name, T)
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise InvalidInputError(f"{name} has a rotation block that is not a rotation matrix.")


class ArmKinematics:
    """FK, Jacobian and IK for the TCP site of a model that contains the iiwa."""

    def __init__(self, model: mujoco.MjModel, config: IKConfig = IKConfig()) -> None:
        self.model = model
        self.config = config
        self._data = mujoco.MjData(model)
        joint_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in robot_mjcf.ARM_JOINTS]
        self.qpos_adr = np.array([model.jnt_qposadr[j] for j in joint_ids])
        self.dof_adr = np.array([model.jnt_dofadr[j] for j in joint_ids])
        self.q_lower = model.jnt_range[joint_ids, 0].copy()
        self.q_upper = model.jnt_range[joint_ids, 1].copy()
        self.dq_limit = np.asarray(IIWA14.dq_limits_rad_s)
        self.site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, robot_mjcf.TCP_SITE)
        self.q_rest = np.clip(np.asarray(_home()), self.q_lower, self.q_upper)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    @classmethod
    def for_robot(cls, config: IKConfig = IKConfig()) -> ArmKinematics:
        """Kinematics of the robot alone (:func:`~dualmanip.robot.mjcf.robot_model_xml`): what a method may
        use, on a real cell as in simulation — no cell, no objects."""
        return cls(_robot_model(), config)

    # -- forward -------------------------------------------------------------------------------------
    def _set(self, q: FloatArray) -> None:
        self._data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, self._data)

    def fk(self, q: FloatArray) -> FloatArray:
        """``T_world_tcp`` at joint angles ``q`` (7,)."""
        self._set(np.asarray(q, dtype=float))
        return make_T(
            self._data.site_xmat[self.site_id].reshape(3, 3).copy(), self._data.site_xpos[self.site_id].copy()
        )

    def body_positions(self, q: FloatArray, bodies: list[str]) -> FloatArray:
        """World positions of the named bodies' frames at ``q`` (for kinematics checks)."""
        self._set(np.asarray(q, dtype=float))
        ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies]
        return self._data.xpos[ids].copy()

    def jacobian(self) -> FloatArray:
        """6x7 TCP Jacobian (linear; angular, world frame) at the last configuration set."""
        mujoco.mj_comPos(self.model, self._data)
        mujoco.mj_jacSite(self.model, self._data, self._jacp, self._jacr, self.site_id)
        return np.vstack([self._jacp[:, self.dof_adr], self._jacr[:, self.dof_adr]])

    # -- inverse -------------------------------------------------------------------------------------
    def pose_error(self, q: FloatArray, T_target: FloatArray) -> FloatArray:
        """6-vector (position m; rotation vector rad, world frame) from the TCP at ``q`` to the target."""
        T = self.fk(q)
        dp = T_target[:3, 3] - T[:3, 3]
        return np.concatenate([dp, rotation_vector(T_target[:3, :3] @ T[:3, :3].T)])

    def dls_step(
        self, q: FloatArray, T_target: FloatArray, *, max_step_rad: float | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """One damped-least-squares step; returns (q_next, error before the step)."""
        c = self.config
        err = self.pose_error(q, T_target)
        J = self.jacobian()
        w = np.array([1, 1, 1, c.rotation_weight_m, c.rotation_weight_m, c.rotation_weight_m])
        Jw, ew = J * w[:, None], err * w
        lam = c.damping * min(1.0, float(ew @ ew) * 100.0)  # LM-style: damping fades near the goal
        JJt = Jw @ Jw.T + (lam + 1e-9) * np.eye(6)
        dq = Jw.T @ np.linalg.solve(JJt, ew)
        # Null-space pull toward the rest posture keeps the redundant elbow away from limits; the
        # projector uses the exact pseudo-inverse so it never leaks into the task-space error.
        N = np.eye(7) - np.linalg.pinv(Jw, rcond=1e-4) @ Jw
        dq += c.null_space_gain * N @ (self.q_rest - q)
        limit = c.max_step_rad if max_step_rad is None else max_step_rad
        scale = np.max(np.abs(dq)) / limit
        if scale > 1.0:
            dq /= scale
        return np.clip(q + dq, self.q_lower, self.q_upper), err

    def solve(
        self, T_world_tcp: FloatArray, q_seed: FloatArray | None = None, *, rng: np.random.Generator | None = None
    ) -> IKResult:
        """IK for a target TCP pose. Never raises for unreachable targets: check ``reachable``."""
        check_pose(T_world_tcp, "IK target")
        c = self.config
        rng = rng if rng is not None else np.random.default_rng(0)
        seeds = [self.q_rest if q_seed is None else np.clip(np.asarray(q_seed, float), self.q_lower, self.q_upper)]
        best: IKResult | None = None
        total_iters = 0
        for restart in range(c.max_restarts + 1):
            q = seeds[0] if restart == 0 else rng.uniform(self.q_lower, self.q_upper) * 0.8
            for it in range(c.max_iterations):
                q_next, err = self.dls_step(q, T_world_tcp)
                total_iters += 1
                pe, re = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
                if pe < c.position_tol_m and re < c.rotation_tol_rad:
                    return IKResult(q, True, pe, re, total_iters, restart)
                if it > 20 and best is not None and np.linalg.norm(q_next - q) < 1e-7:
                    break  # stalled at a limit or a local minimum: restart
                q = q_next
            pe, re = self._errors(q, T_world_tcp)
            if (
                best is None
                or pe + c.rotation_weight_m * re < best.position_error_m + c.rotation_weight_m * best.rotation_error_rad
            ):
                best = IKResult(q, False, pe, re, total_iters, restart)
        assert best is not None
        return best

    def _errors(self, q: FloatArray, T_target: FloatArray) -> tuple[float, float]:
        T = self.fk(q)
        return float(np.linalg.norm(T_target[:3, 3] - T[:3, 3])), rotation_angle_rad(T[:3, :3], T_target[:3, :3])


def _home() -> tuple[float, ...]:
    from dualmanip.robot.spec import Q_HOME_RAD

    return Q_HOME_RAD


@functools.lru_cache(maxsize=1)
def _robot_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(robot_mjcf.robot_model_xml())
