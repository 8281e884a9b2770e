"""Feasibility of a grasp before it reaches the robot (paper, "Feasibility Checking").

A grasp ``T_world_grasp`` (TCP pose: z = approach, y = closing axis) with pre-close opening ``opening_m``
is checked, in this order (cheap geometry first, IK last):

``confidence``          the correspondence confidence of a transferred grasp is high enough;
``opening``             the opening is inside the 2F-140 stroke;
``table``               no part of the gripper goes below the table top at the pre-grasp or the grasp;
``approach_collision``  the open gripper, moved straight from the pre-grasp (0.12 m back along the
                        approach, as the pick primitive does) to the grasp, sweeps no scene point and no
                        point of the target object (object points in a pad, finger link or the housing
                        mean the gripper runs into the object);
``between_pads``        there is something of the target object between the pads;
``closing_collision``   closing the pads onto the object squeezes no other scene point, and the finger
                        links, following the pads in, hit nothing;
``intended_contacts``   the points the pads touch first are mostly inside the grounded region mask —
                        otherwise the grasp would close on an unintended part (the snake's head instead
                        of its middle);
``reachability``        the pre-grasp and the grasp are in the workspace and have IK solutions. A
                        parallel-jaw grasp equals itself turned 180° about the approach; the twin nearer
                        the current wrist orientation is tried first, then the other, and the verdict
                        carries the one used.

Swept volumes are exact (each gripper part is a box translated along one of its own axes), not
sampled at a few poses, so a thin wall cannot slip between two samples. Up to
``collision_tolerance_points`` points inside the swept gripper are taken as depth noise.

Every verdict is signed by the checker that issued it and bound to the exact pose and opening it was
computed for, so the :mod:`~dualmanip.interaction.gate` can refuse stale, altered or hand-made verdicts.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from scipy.spatial import cKDTree

from dualmanip.errors import InvalidInputError, WorkspaceError, require_finite
from dualmanip.interaction.gripper_model import (
    FINGER_PARTS,
    PAD_PARTS,
    PARTS,
    as_points,
    between_pads,
    gripper_boxes,
    to_tcp,
)
from dualmanip.robot.kinematics import ArmKinematics, Workspace, check_pose
from dualmanip.robot.pick import PickConfig, offset_along_approach
from dualmanip.robot.spec import ROBOTIQ_2F140, GripperSpec
from dualmanip.types import FloatArray

CHECKS = (
    "confidence",
    "opening",
    "table",
    "approach_collision",
    "between_pads",
    "closing_collision",
    "intended_contacts",
    "reachability",
)


@dataclass(frozen=True)
class FeasibilityConfig:
    min_confidence: float = 0.5
    pregrasp_offset_m: float = PickConfig.pregrasp_offset_m  # the pick primitive's straight final approach
    table_z_m: float = 0.0
    table_margin_m: float = 0.002
    collision_margin_m: float = 0.002  # every gripper box grows by this much (depth noise, servo error)
    collision_tolerance_points: int = 3  # this many points inside the swept gripper are taken as noise
    object_match_radius_m: float = 0.003  # scene points this close to an object point are the object itself
    min_points_between_pads: int = 5
    contact_patch_depth_m: float = 0.004  # points this close to the outermost one are in the pad's contact patch
    contact_region_min_fraction: float = 0.6  # of each pad's contact patch that must lie in the region mask
    fail_fast: bool = True  # stop at the first failed check (keeps rejections cheap: IK runs last)


@dataclass(frozen=True, eq=False)
class FeasibilityVerdict:
    """Outcome of :meth:`FeasibilityChecker.check`.

    ``checks`` maps each check that ran (all of :data:`CHECKS` unless ``fail_fast`` stopped early) to
    whether it passed; ``reasons`` says why each failed one failed. ``T_world_grasp`` is the grasp the
    checks and IK were done for (the requested pose or its 180° twin); ``q_grasp_rad`` and
    ``q_pregrasp_rad`` (7,) are its IK solutions, None unless reachability passed. ``request_key`` binds
    the verdict to the requested pose and opening; ``signature`` to the checker that issued it.
    """

    feasible: bool
    reasons: tuple[str, ...]
    checks: Mapping[str, bool]
    q_grasp_rad: FloatArray | None
    q_pregrasp_rad: FloatArray | None
    T_world_grasp: FloatArray
    opening_m: float
    request_key: str
    signature: str = field(default="", repr=False)


def grasp_key(T_world_grasp: FloatArray, opening_m: float) -> str:
    """Hash of a grasp pose and opening rounded to a micrometre (binds a verdict to its request)."""
    T = np.round(np.asarray(T_world_grasp, dtype=float), 6) + 0.0  # + 0.0 folds -0.0 into 0.0
    o = np.round(np.asarray([opening_m], dtype=float), 6) + 0.0
    return hashlib.sha256(T.tobytes() + o.tobytes()).hexdigest()[:32]


def symmetric_twin(T_world_grasp: FloatArray) -> FloatArray:
    """The same parallel-jaw grasp turned 180° about its approach axis."""
    T = np.array(T_world_grasp, dtype=float)
    T[:3, :2] *= -1.0
    return T


class FeasibilityChecker:
    """Checks grasps for one arm (its kinematics) against scene and object point clouds."""

    def __init__(
        self,
        kinematics: ArmKinematics,
        config: FeasibilityConfig = FeasibilityConfig(),
        *,
        workspace: Workspace = Workspace(),
        spec: GripperSpec = ROBOTIQ_2F140,
    ) -> None:
        self.kin = kinematics
        self.config = config
        self.workspace = workspace
        self.spec = spec
        self._secret = secrets.token_bytes(32)
        open_boxes = gripper_boxes(spec.stroke_m, spec)
        # Farthest any gripper point gets from the TCP: scene points farther than this from the approach
        # segment can never collide, so they are dropped before any per-point work.
        self._reach_m = max(float(np.linalg.norm(b.corners(), axis=1).max()) for b in open_boxes.values())

    # -- public ----------------------------------------------------------------------------------------
    def check(
        self,
        T_world_grasp: FloatArray,
        opening_m: float,
        *,
        scene_points: FloatArray,
        object_points: FloatArray,
        region_mask: np.ndarray,
        confidence: float = 1.0,
        q_seed: FloatArray | None = None,
    ) -> FeasibilityVerdict:
        """Check one grasp. ``scene_points`` (N, 3): the scene cloud in the world frame (it may include the
        object; points within ``object_match_radius_m`` of an object point are treated as the object);
        ``object_points`` (M, 3): the target object's cloud; ``region_mask`` (M,) bool: the grounded
        region on it; ``q_seed`` (7,): the arm's current joints (IK seed and twin choice).

        Raises :class:`InvalidInputError` for malformed input (empty or NaN clouds, a non-rigid pose, a
        mask of the wrong length, NaN confidence); every geometric failure is a verdict, never an error."""
        T = np.asarray(T_world_grasp, dtype=float)
        check_pose(T, "grasp pose")
        opening, conf = float(opening_m), float(confidence)
        if not np.isfinite(opening) or not np.isfinite(conf):
            raise InvalidInputError(f"opening ({opening_m!r} m) and confidence ({confidence!r}) must be finite.")
        scene = as_points("scene_points", scene_points)
        obj = as_points("object_points", object_points)
        mask = np.asarray(region_mask)
        if mask.shape != (len(obj),) or mask.dtype != bool:
            raise InvalidInputError(
                f"region_mask must be a ({len(obj)},) bool array over object_points, got {mask.dtype} {mask.shape}."
            )
        if q_seed is not None:
            q_seed = np.asarray(q_seed, dtype=float)
            if q_seed.shape != (7,):
                raise InvalidInputError(f"q_seed must be the 7 arm joints, got shape {q_seed.shape}.")
            require_finite("q_seed", q_seed)

        built: list[_Context] = []

        def geo() -> _Context:  # the geometry is built only once a check needs it
            if not built:
                built.append(_Context(self, T, opening, scene, obj, mask))
            return built[0]

        steps: list[tuple[str, Callable[[], str | None]]] = [
            ("confidence", lambda: self._confidence(conf)),
            ("opening", lambda: self._opening(opening)),
            ("table", lambda: geo().table()),
            ("approach_collision", lambda: geo().approach_collision()),
            ("between_pads", lambda: geo().between_pads()),
            ("closing_collision", lambda: geo().closing_collision()),
            ("intended_contacts", lambda: geo().intended_contacts()),
            ("reachability", lambda: geo().reachability(q_seed)),
        ]
        checks: dict[str, bool] = {}
        reasons: list[str] = []
        for name, step in steps:
            reason = step()
            checks[name] = reason is None
            if reason is not None:
                reasons.append(reason)
                if self.config.fail_fast:
                    break
        feasible = not reasons and all(checks.get(c, False) for c in CHECKS)
        ctx = built[0] if built else None
        T_used = ctx.T_used if ctx is not None and ctx.T_used is not None else T
        return self._signed(
            FeasibilityVerdict(
                feasible=feasible,
                reasons=tuple(reasons),
                checks=MappingProxyType(checks),
                q_grasp_rad=_frozen(ctx.q_grasp) if feasible and ctx else None,
                q_pregrasp_rad=_frozen(ctx.q_pregrasp) if feasible and ctx else None,
                T_world_grasp=_readonly(T_used),
                opening_m=opening,
                request_key=grasp_key(T, opening),
            )
        )

    def verify(self, verdict: object) -> bool:
        """True if ``verdict`` was issued by this checker and has not been altered since."""
        if not isinstance(verdict, FeasibilityVerdict):
            return False
        return hmac.compare_digest(verdict.signature, self._digest(verdict))

    # -- signing ---------------------------------------------------------------------------------------
    def _digest(self, v: FeasibilityVerdict) -> str:
        parts = [
            v.request_key,
            grasp_key(v.T_world_grasp, v.opening_m),
            str(bool(v.feasible)),
            repr(tuple(v.reasons)),
            repr(sorted(dict(v.checks).items())),
        ]
        for q in (v.q_grasp_rad, v.q_pregrasp_rad):
            parts.append("none" if q is None else np.asarray(q, float).tobytes().hex())
        return hmac.new(self._secret, "|".join(parts).encode(), hashlib.sha256).hexdigest()

    def _signed(self, v: FeasibilityVerdict) -> FeasibilityVerdict:
        object.__setattr__(v, "signature", self._digest(v))
        return v

    # -- the checks that need no geometry ------------------------------------------------------------------
    def _confidence(self, conf: float) -> str | None:
        c = self.config.min_confidence
        return None if conf >= c else f"low correspondence confidence {conf:.2f} < {c:.2f}"

    def _opening(self, opening: float) -> str | None:
        if 0.0 < opening <= self.spec.stroke_m + 1e-9:
            return None
        return f"opening {opening * 1000:.1f} mm is outside the gripper's 0-{self.spec.stroke_m * 1000:.0f} mm stroke"


class _Context:
    """The per-request geometry: clouds cropped to the gripper's reach and expressed in the TCP frame."""

    def __init__(
        self,
        checker: FeasibilityChecker,
        T: FloatArray,
        opening: float,
        scene: FloatArray,
        obj: FloatArray,
        mask: np.ndarray,
    ) -> None:
        self.c, self.cfg, self.spec = checker, checker.config, checker.spec
        self.T, self.opening = T, opening
        self.T_pre = offset_along_approach(T, self.cfg.pregrasp_offset_m)
        self.T_used: FloatArray | None = None
        self.q_grasp: FloatArray | None = None
        self.q_pregrasp: FloatArray | None = None
        reach = checker._reach_m + self.cfg.collision_margin_m + 1e-3
        scene = scene[_near_segment(scene, self.T_pre[:3, 3], T[:3, 3], reach)]
        keep_obj = _near_segment(obj, self.T_pre[:3, 3], T[:3, 3], reach)
        obj, self.mask = obj[keep_obj], mask[keep_obj]
        if len(scene) and len(obj) and self.cfg.object_match_radius_m > 0:
            d, _ = cKDTree(obj).query(scene, k=1, distance_upper_bound=self.cfg.object_match_radius_m)
            scene = scene[~np.isfinite(d)]
        self.scene_l, self.obj_l = to_tcp(T, scene), to_tcp(T, obj)
        self.boxes = gripper_boxes(opening, self.spec)
        self.obj_between = between_pads(self.obj_l, opening, self.spec)
        self.scene_between = between_pads(self.scene_l, opening, self.spec)

    def table(self) -> str | None:
        closed = gripper_boxes(0.0, self.spec)
        corners = np.concatenate(
            [b.corners() for b in self.boxes.values()] + [closed[p].corners() for p in PAD_PARTS + FINGER_PARTS]
        )
        lowest = float("inf")
        where = ""
        for name, T in (("grasp", self.T), ("pre-grasp", self.T_pre)):
            z = float((corners @ T[:3, :3].T + T[:3, 3])[:, 2].min())
            if z < lowest:
                lowest, where = z, name
        limit = self.cfg.table_z_m + self.cfg.table_margin_m
        if lowest >= limit:
            return None
        return (
            f"below the table: the gripper reaches z={lowest:.3f} m at the {where}, under the table top "
            f"{self.cfg.table_z_m:.3f} m + {self.cfg.table_margin_m * 1000:.0f} mm margin"
        )

    def approach_collision(self) -> str | None:
        d, m = self.cfg.pregrasp_offset_m, self.cfg.collision_margin_m
        pts = np.concatenate([self.scene_l, self.obj_l])
        is_obj = np.arange(len(pts)) >= len(self.scene_l)
        hit = np.zeros(len(pts), dtype=bool)
        s_first, parts = 1.0, []
        for name, box in self.boxes.items():
            inside = box.shifted([0.0, 0.0, -d]).span(box).contains(pts, m)
            if inside.any():
                parts.append(name)
                # The gripper, u metres back along the approach, holds the point while u <= hi_z - z:
                # the earliest such u on the way in is the first contact.
                u = np.minimum(d, box.hi[2] + m - pts[inside, 2])
                s_first = min(s_first, float((1.0 - u / d).min()) if d > 0 else 1.0)
            hit |= inside
        n = int(hit.sum())
        if n <= self.cfg.collision_tolerance_points:
            return None
        what = _what(hit & ~is_obj, hit & is_obj)
        return (
            f"collision during approach with the {what} ({n} points in the {'/'.join(parts)} volume at "
            f"s={max(s_first, 0.0):.2f}, {(1 - max(s_first, 0.0)) * d * 1000:.0f} mm before the grasp)"
        )

    def between_pads(self) -> str | None:
        n, need = int(self.obj_between.sum()), self.cfg.min_points_between_pads
        if n >= need:
            return None
        return f"nothing between the pads: {n} points of the target object in the closing region (need {need})"

    def _contacts(self) -> tuple[float, float] | None:
        """Where the pads stop: the outermost object points between them along y (-y side, +y side)."""
        if not self.obj_between.any():
            return None
        y = self.obj_l[self.obj_between, 1]
        return float(y.min()), float(y.max())

    def closing_collision(self) -> str | None:
        h, m = self.opening / 2, self.cfg.collision_margin_m
        contacts = self._contacts()
        y_lo, y_hi = contacts if contacts is not None else (0.0, 0.0)
        # The finger links follow the pads in: sweep each from open to where its pad stops.
        stops = {"finger_left": float(np.clip(y_hi, 0.0, h)), "finger_right": float(np.clip(-y_lo, 0.0, h))}
        pts = np.concatenate([self.scene_l, self.obj_l])
        is_obj = np.arange(len(pts)) >= len(self.scene_l)
        hit = np.concatenate([self.scene_between, np.zeros(len(self.obj_l), dtype=bool)])  # squeezed by the pads
        parts = ["pads"] if hit.any() else []
        for name in FINGER_PARTS:
            closed = gripper_boxes(2 * stops[name], self.spec)[name]
            inside = closed.span(self.boxes[name]).contains(pts, m)
            if inside.any():
                parts.append(name)
            hit |= inside
        n = int(hit.sum())
        if n <= self.cfg.collision_tolerance_points:
            return None
        what = _what(hit & ~is_obj, hit & is_obj)
        return f"collision while closing: {n} points of the {what} in the {'/'.join(parts)} path"

    def intended_contacts(self) -> str | None:
        contacts = self._contacts()
        if contacts is None:
            return "unintended grasp: the pads would close on no part of the target object"
        y_lo, y_hi = contacts
        y, depth = self.obj_l[:, 1], self.cfg.contact_patch_depth_m
        worst_side, worst = "", 1.0
        patches = {"right": y <= y_lo + depth, "left": y >= y_hi - depth}
        for side, near in patches.items():
            patch = self.obj_between & near
            frac = float(self.mask[patch].mean())
            if frac < worst:
                worst_side, worst = side, frac
        if worst >= self.cfg.contact_region_min_fraction:
            return None
        return (
            f"unintended grasp: the pads would close on points outside the intended region "
            f"({(1 - worst) * 100:.0f}% of the {worst_side} pad's contact patch lies outside the region mask)"
        )

    def reachability(self, q_seed: FloatArray | None) -> str | None:
        kin = self.c.kin
        R_ref = kin.fk(kin.q_rest if q_seed is None else q_seed)[:3, :3]
        twin = symmetric_twin(self.T)
        twins = [self.T, twin]
        if np.trace(R_ref.T @ twin[:3, :3]) > np.trace(R_ref.T @ self.T[:3, :3]):
            twins.reverse()
        first_failure = ""
        for T in twins:
            T_pre = offset_along_approach(T, self.cfg.pregrasp_offset_m)
            try:
                self.c.workspace.check(T)
                self.c.workspace.check(T_pre)
            except WorkspaceError as e:
                return f"unreachable: {e}"  # position-only: the twin is no better
            pre = kin.solve(T_pre, q_seed)
            res, where = pre, "pre-grasp"
            if pre.reachable:
                res, where = kin.solve(T, pre.q_rad), "grasp"
                if res.reachable:
                    self.T_used, self.q_pregrasp, self.q_grasp = T, pre.q_rad, res.q_rad
                    return None
            first_failure = first_failure or (
                f"unreachable: IK error {res.position_error_m * 1000:.1f} mm / "
                f"{np.rad2deg(res.rotation_error_rad):.1f}° at the {where}"
            )
        return f"{first_failure} (both 180° twins tried)"


def _near_segment(points: FloatArray, a: FloatArray, b: FloatArray, radius_m: float) -> np.ndarray:
    """(N,) bool: points within ``radius_m`` of the segment a-b."""
    ab = b - a
    t = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1) <= radius_m


def _what(scene_hit: np.ndarray, object_hit: np.ndarray) -> str:
    if scene_hit.any() and object_hit.any():
        return "scene and the target object"
    return "target object" if object_hit.any() else "scene"


def _readonly(a: FloatArray) -> FloatArray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


def _frozen(a: FloatArray | None) -> FloatArray | None:
    return None if a is None else _readonly(a)


__all__ = [
    "CHECKS",
    "PARTS",
    "FeasibilityChecker",
    "FeasibilityConfig",
    "FeasibilityVerdict",
    "grasp_key",
    "symmetric_twin",
]
