"""Pose optimisation: ``T* = argmin_T sum_k lambda_k E_k(T)`` over SE(3), then a pose the arm can reach.

The unknown is ``T = T_world_object`` (the held object's target pose); the end-effector target follows as
``T_world_tcp = T @ inv(T_tcp_object)`` with the in-hand transform the method estimated at grasp time. The
pose is parametrised as ``(t, w)``: translation and a rotation vector applied to a start rotation, and
solved with SciPy's trust-region least squares on the stacked residuals ``sqrt(lambda_k) r_k(T)`` plus

* a weak pull (``regularization``) towards the reference pose (the object where it is now): among the poses
  that satisfy the constraints equally, the nearest one wins, so the wrist does not spin for nothing;
* with kinematics, a workspace term: the TCP stays above the table and inside the arm's reach sphere;
* a **reachability term** from :class:`~dualmanip.robot.kinematics.ArmKinematics`: when IK cannot reach a
  solution's TCP pose, the solve is repeated with a residual pulling the TCP towards the closest pose the
  arm does reach (twice at most), so a reachable compromise beats an exact but impossible pose.

Multi-start over yaw (the constraints of a placement often leave the heading free or symmetric; the best
heading is the one the arm reaches with its joints away from their limits), then over the same headings
turned upside down (only when no upright start gives a full solution), and a warm start for re-solves
(the previous :class:`SolveResult` is tried first and kept when it still satisfies and is reachable).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dualmanip.geometry import invert_T, make_T, rotation_angle_rad, yaw_matrix
from dualmanip.robot.kinematics import ArmKinematics, Workspace
from dualmanip.semantic.constraints import ANGLE_SCALE_M, ConstraintSet
from dualmanip.types import FloatArray


@dataclass(frozen=True)
class SolverConfig:
    yaw_starts_deg: tuple[float, ...] = (0.0, 90.0, -90.0, 180.0, 45.0, -45.0, 135.0, -135.0)
    regularization: float = 1e-3  # weight of the pull to the reference pose, relative to a constraint's 1
    reach_weight: float = 1.0
    reach_rounds: int = 2
    joint_margin_rad: float = 0.3  # a solution this close to a joint limit counts as a worse one
    max_nfev: int = 200
    workspace: Workspace = field(default_factory=Workspace)


@dataclass(frozen=True)
class SolveResult:
    """A solved stage target. ``residuals``: per relation label, its violation (m; angles as chords at 5 cm/rad).

    ``satisfied``: every relation within its tolerance; ``reachable``: IK found joints within tolerance and
    limits (None when no kinematics was given); ``q_rad``: those joints; ``joint_margin_rad``: their distance
    to the nearest limit."""

    T_world_object: FloatArray
    T_world_tcp: FloatArray
    residuals: dict[str, float]
    satisfied: bool
    reachable: bool | None
    cost: float
    solve_time_s: float
    starts: int
    q_rad: FloatArray | None = None
    joint_margin_rad: float | None = None

    @property
    def ok(self) -> bool:
        """Satisfied and (when checked) reachable: safe to send to the robot."""
        return self.satisfied and self.reachable is not False


class _Problem:
    """Residuals of one stage over x = (t (3), w (3)) with R = exp(w) @ R0."""

    def __init__(
        self,
        constraints: ConstraintSet,
        T_obj_tcp: FloatArray,
        T_ref: FloatArray,
        R0: FloatArray,
        config: SolverConfig,
        with_robot: bool,
    ) -> None:
        self.c, self.T_obj_tcp, self.T_ref, self.R0, self.cfg = constraints, T_obj_tcp, T_ref, R0, config
        self.with_robot = with_robot
        self.sqrt_w = [np.sqrt(r.weight) for r in constraints.relations]
        self.T_reach: FloatArray | None = None
        self.regularization = config.regularization

    def pose(self, x: FloatArray) -> FloatArray:
        return make_T(Rotation.from_rotvec(x[3:]).as_matrix() @ self.R0, x[:3])

    def residuals(self, x: FloatArray) -> FloatArray:
        T = self.pose(x)
        parts = [sw * r.residual(T) for sw, r in zip(self.sqrt_w, self.c.relations, strict=True)]
        eps = np.sqrt(self.regularization)
        rot_ref = Rotation.from_matrix(self.T_ref[:3, :3].T @ T[:3, :3]).as_rotvec()
        parts.append(eps * np.concatenate([T[:3, 3] - self.T_ref[:3, 3], ANGLE_SCALE_M * rot_ref]))
        T_tcp = T @ self.T_obj_tcp
        p = T_tcp[:3, 3]
        if self.with_robot:
            ws = self.cfg.workspace
            reach = float(np.linalg.norm(p - np.asarray(ws.shoulder_world_m))) - (ws.max_radius_m - 0.02)
            parts.append(np.array([max(ws.min_z_m + 0.005 - p[2], 0.0), max(reach, 0.0)]))
        if self.T_reach is not None:
            rot = Rotation.from_matrix(self.T_reach[:3, :3].T @ T_tcp[:3, :3]).as_rotvec()
            parts.append(
                np.sqrt(self.cfg.reach_weight) * np.concatenate([p - self.T_reach[:3, 3], ANGLE_SCALE_M * rot])
            )
        return np.concatenate(parts)

    def solve(self, x0: FloatArray) -> FloatArray:
        """Solve with the pull to the reference, then polish with it nearly off: the first solve picks the
        nearest of equally good poses, the polish removes the pull's bias on the constraints."""
        kw = {"method": "trf", "max_nfev": self.cfg.max_nfev, "x_scale": 0.1}
        self.regularization = self.cfg.regularization
        x = least_squares(self.residuals, x0, **kw).x
        self.regularization = self.cfg.regularization * 1e-6
        x = least_squares(self.residuals, x, **kw).x
        self.regularization = self.cfg.regularization
        return x


def _margin(kin: ArmKinematics, q: FloatArray) -> float:
    return float(np.min(np.minimum(q - kin.q_lower, kin.q_upper - q)))


def solve_pose(
    constraints: ConstraintSet,
    T_tcp_object: FloatArray,
    *,
    T_world_object_ref: FloatArray,
    kinematics: ArmKinematics | None = None,
    q_seed: FloatArray | None = None,
    warm_start: SolveResult | None = None,
    config: SolverConfig = SolverConfig(),
) -> SolveResult:
    """Solve one stage (see the module doc). ``T_world_object_ref``: the object's pose now (the reference
    the regulariser pulls to and the yaw starts turn); ``q_seed``: the arm's joints now (the IK seed)."""
    t0 = time.perf_counter()
    T_obj_tcp = invert_T(np.asarray(T_tcp_object, float))
    T_ref = np.asarray(T_world_object_ref, float)
    starts: list[FloatArray] = []
    if warm_start is not None:
        starts.append(warm_start.T_world_object[:3, :3])
    starts += [yaw_matrix(np.deg2rad(d)) @ T_ref[:3, :3] for d in config.yaw_starts_deg]
    # Then upside-down starts: tried only when no yaw of the reference pose gives a full solution.
    starts += [
        yaw_matrix(np.deg2rad(d)) @ T_ref[:3, :3] @ np.diag([1.0, -1.0, -1.0]) for d in config.yaw_starts_deg[:4]
    ]
    best: SolveResult | None = None
    best_key: tuple[float, ...] | None = None
    n = 0
    for k, R0 in enumerate(starts):
        n += 1
        prob = _Problem(constraints, T_obj_tcp, T_ref, R0, config, kinematics is not None)
        x0 = np.concatenate(
            [warm_start.T_world_object[:3, 3] if (k == 0 and warm_start) else T_ref[:3, 3], np.zeros(3)]
        )
        x = prob.solve(x0)
        T = prob.pose(x)
        reachable, q, margin = None, None, None
        if kinematics is not None:
            ik = kinematics.solve(T @ T_obj_tcp, q_seed)
            for _ in range(config.reach_rounds if not ik.reachable else 0):
                prob.T_reach = kinematics.fk(ik.q_rad)
                x = prob.solve(x)
                T = prob.pose(x)
                ik = kinematics.solve(T @ T_obj_tcp, ik.q_rad)
                if ik.reachable:
                    break
            reachable, q, margin = ik.reachable, ik.q_rad, _margin(kinematics, ik.q_rad)
        sat = constraints.satisfied(T)
        cost = constraints.total_cost(T)
        # Rank: satisfied and reachable first, then joints clear of their limits, then the least turn.
        key = (
            0.0 if (sat and reachable is not False) else 1.0,
            0.0 if (margin is None or margin >= config.joint_margin_rad) else 1.0,
            rotation_angle_rad(T[:3, :3], T_ref[:3, :3]),
            cost,
        )
        if best_key is None or key < best_key:
            best_key = key
            best = SolveResult(
                T_world_object=T,
                T_world_tcp=T @ T_obj_tcp,
                residuals=constraints.violations(T),
                satisfied=sat,
                reachable=reachable,
                cost=cost,
                solve_time_s=0.0,
                starts=0,
                q_rad=q,
                joint_margin_rad=margin,
            )
        if best_key[:2] == (0.0, 0.0):
            break  # starts go from the least turn outwards: the first that fully works is kept
    assert best is not None
    return SolveResult(**{**best.__dict__, "solve_time_s": time.perf_counter() - t0, "starts": n})
