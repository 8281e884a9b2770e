"""The interaction module's settings and the maths of its shared rules (blind frames, unchanged scene,
deadband); :mod:`dualmanip.methods.interaction` applies them, the same for every method."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from dualmanip.interaction.feasibility import FeasibilityConfig
from dualmanip.robot.gripper import GraspDetector
from dualmanip.types import FloatArray


def _default_feasibility() -> FeasibilityConfig:
    # A real depth cloud has a few stray points anywhere; ~10k-point scene clouds get a little more slack.
    return FeasibilityConfig(collision_tolerance_points=12, contact_region_min_fraction=0.5)


@dataclass(frozen=True)
class InteractionConfig:
    """The interaction module's settings (see the module docstring for where each acts)."""

    planner: str = "embedded"
    max_replans: int = 3
    failures_to_replan: int = 8  # consecutive lost / refused updates before a semantic re-plan (0.8 s at 10 Hz)
    region_radius_m: float = 0.01  # an observed point this close to the planned region is in the region
    min_tcp_z_m: float = 0.022  # floor for adapted grasps: pads (38 mm long) 3 mm above the table top
    min_tilt_deg: float = 5.0  # an adapted grasp's tilt below this is the tracker's noise (level_small_tilt)
    backoff_m: float = 0.15  # rise this much (gripper open) before a re-plan looks at the scene
    # The plan's grasp re-checked on the latest frame: "resegment" its grounded region there, or "carry"
    # the planned region over unmoved (points within region_radius_m of it)
    plan_region: Literal["resegment", "carry"] = "resegment"
    # Fewer object points than this on a frame (the arm hides the object from the fixed camera, the wrist
    # camera is inside its minimum range): the frame says nothing, the arm keeps to the last approved grasp
    # and the frame does not count towards a re-plan. 0: off.
    blind_points: int = 64
    # The scene has not changed since the pursued grasp was last approved from a fresh adaptation when at
    # least `unchanged_fraction` of this frame's object points lie within `unchanged_tol_m` of that frame's
    # object cloud (an occluded view is a subset of it; a moved object is not): the pursued grasp is then
    # re-checked on this frame without a new adaptation.
    unchanged: bool = True
    unchanged_tol_m: float = 0.008
    unchanged_fraction: float = 0.9
    # A proposal this close to the pursued grasp (TCP distance, rotation) is the adaptation's noise, not a
    # change of the scene: the pursued grasp is kept (and re-checked on this frame). 0: off.
    deadband_m: float = 0.012
    deadband_deg: float = 12.0
    feasibility: FeasibilityConfig = field(default_factory=_default_feasibility)
    # The initial grasp: candidates whose pinch lies farther than this from the object's seen centroid,
    # across the closing axis (the lever its weight turns it by in the pads), are tried last, after the
    # region's extent grasps when no other is left (methods/semantic_job.py, initial_grasp). None: off.
    max_grasp_lever_m: float | None = 0.03
    # How the pick and the hold watch read the fingers (holding, or closed on nothing).
    grasp_detector: GraspDetector = field(default_factory=GraspDetector)
    # True: a plain placement (not an insertion) is lowered from its planned release until the wrist feels
    # the support take the object, then let go (robot/touch_down.py); False: let go at the planned pose.
    touch_down: bool = False
    # True: the release opens the fingers at a bounded speed (robot/place.py, GENTLE_OPEN_SPEED_M_S); False:
    # the command jumps to open at once (a simulated finger then snaps open). All three flags off: the
    # stored grid's behaviour (what turning them on did: docs/experiments/2026-12-25-release.md).
    gentle_release: bool = False
    # True: a tall held object's "up" is its long axis (semantic/anchors.py, shape_up), so one the fingers
    # turned as they closed is stood upright; False: its up is the world's up as it hangs.
    own_up: bool = False


def within_deadband(T_a: FloatArray, T_b: FloatArray, dist_m: float, angle_rad: float) -> bool:
    """True when the two grasp poses (4, 4) are closer than ``dist_m`` and ``angle_rad`` apart, the 180°
    twin about the approach axis counting as the same grasp (a parallel gripper is symmetric)."""
    if np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]) >= dist_m:
        return False
    R = T_a[:3, :3].T @ T_b[:3, :3]
    flip = np.diag([-1.0, -1.0, 1.0])  # 180° about the TCP's z (approach)
    ang = [np.arccos(np.clip((np.trace(M) - 1) / 2, -1.0, 1.0)) for M in (R, flip @ R)]
    return bool(min(ang) < angle_rad)


def unchanged_since(ref_tree: cKDTree | None, points_m: FloatArray, tol_m: float, fraction: float) -> bool:
    """True when at least ``fraction`` of this frame's object points (N, 3) lie within ``tol_m`` of the
    reference frame's object cloud (``ref_tree``): the object has not moved since then. A view the arm now
    partly occludes is a subset of the reference and still counts as unchanged; a moved object does not."""
    if ref_tree is None or len(points_m) == 0:
        return False
    d, _ = ref_tree.query(points_m, distance_upper_bound=tol_m)
    return bool(np.mean(np.isfinite(d)) >= fraction)
