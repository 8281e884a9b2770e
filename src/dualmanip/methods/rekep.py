"""ReKep-like baseline: sparse keypoints on the object, tracked in 2-D on RGB, lifted with depth
(paper, "Baselines" (1); ReKep tracks its keypoints with CoTracker3).

Per plan (:meth:`ReKep.begin_grasp`), on the fixed camera's frame the plan was made on:

* **keypoints**: farthest-point samples of the object's visible surface (``n_keypoints``), each snapped
  to the most trackable pixel nearby (largest minimum eigenvalue of the image gradient, inside the
  eroded object mask), plus one keypoint at each of the two grasp contacts (the visible object pixel
  nearest to it) — ReKep's proposal step, with the grasp's own contacts added;
* **binding**: the grasp is expressed relative to the keypoints near the contacts — the rigid fit weighs
  each keypoint by exp(-d²/2σ²) of its distance d to the grasp (the contact keypoints weigh 1), so the
  grasp follows the motion of the object part it holds;
* the point tracker is run through the frames seen since that snapshot, so it is up to date.

Per frame (:meth:`ReKep.adapt`): track the keypoints (pyramidal Lucas–Kanade with a forward–backward
check, or CoTracker3); lift each to 3-D with depth (the median of the object cloud, fused from both
cameras, that projects onto the keypoint's pixel — the wrist camera's close views are less noisy than
the fixed camera's; a keypoint that left the object has no such points and is invalid); fit the rigid
motion of the keypoints to their reference positions (weighted Kabsch, one trimming pass); move the
grasp with it and carry the grounded region along. Lost keypoints are re-seeded at their predicted pixel
when the object is seen there. Keypoints hidden behind the robot itself (its own pixels, which it knows)
are not failures: with too few visible the last grasp is kept.

Lifted keypoints are a few millimetres noisy, which over a few centimetres is degrees of rotation: the
fit carries a MAP rotation prior (``rotation_sigma_rad`` around "not turned since the plan") that holds
only the directions the keypoints barely span, and tilts below the shared threshold are levelled
(:func:`~dualmanip.methods.levelling.level_small_tilt`). The proposal then goes through feasibility and the
gate like every other method's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dualmanip.cell import FIXED_CAMERA
from dualmanip.errors import ConfigError
from dualmanip.geometric.template import farthest_point_indices
from dualmanip.geometry import weighted_rigid_fit
from dualmanip.methods.adapter import Adaptation, Adapter, Lost, Proposal, carry_region
from dualmanip.methods.levelling import level_small_tilt
from dualmanip.methods.point_tracker import PointTracker, get_tracker
from dualmanip.methods.semantic_job import SemanticResult
from dualmanip.pointcloud import lift_pixels
from dualmanip.types import CameraFrame, FloatArray, Observation


@dataclass(frozen=True)
class ReKepConfig:
    camera: str = FIXED_CAMERA  # the tracker needs a static viewpoint
    tracker: str = "lucas-kanade"  # or "cotracker3" (needs its package and weights)
    n_keypoints: int = 10
    bind_sigma_m: float = 0.04  # keypoints carry the grasp with weight exp(-d²/2σ²), d = distance to the grasp
    snap_radius_px: int = 2  # a proposed keypoint moves to the most trackable pixel this close
    depth_window_px: int = 2  # half-size of the depth window for keypoints the fused cloud does not cover
    contact_max_m: float = 0.03  # a contact keypoint needs a visible object pixel this close to the contact
    inlier_m: float = 0.01  # keypoints this far off the rigid fit are dropped and the fit redone
    point_sigma_m: float = 0.003  # lifted keypoint noise (stereo depth at ~1 m, one pixel of track error)
    rotation_sigma_rad: float = float(np.deg2rad(10.0))  # rotation prior around "not turned since planned"
    reseed_m: float = 0.015  # a lost keypoint is re-seeded where the object is seen this close to its prediction


def project(frame: CameraFrame, points_m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """World points (N, 3) → pixels (N, 2) (u, v) and camera z-depth (N,) in ``frame``."""
    T = frame.T_world_cam
    p = (points_m - T[:3, 3]) @ T[:3, :3]
    k = frame.intrinsics
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([k.fx * p[:, 0] / z + k.cx, k.fy * p[:, 1] / z + k.cy], axis=1)
    return uv, z


def lift(frame: CameraFrame, uv: FloatArray, mask: NDArray[np.bool_], half: int) -> tuple[FloatArray, np.ndarray]:
    """Pixels (K, 2) → world points (K, 3) from the median depth of ``mask``'s valid pixels in a
    (2·half+1)² window; (K,) bool says which had any. Points without depth are NaN."""
    h, w = frame.depth_m.shape
    k = frame.intrinsics
    out = np.full((len(uv), 3), np.nan)
    ok = np.zeros(len(uv), bool)
    for i, (u, v) in enumerate(np.rint(uv).astype(int)):
        if not (0 <= u < w and 0 <= v < h):
            continue
        r0, r1, c0, c1 = max(v - half, 0), min(v + half + 1, h), max(u - half, 0), min(u + half + 1, w)
        d = frame.depth_m[r0:r1, c0:c1][mask[r0:r1, c0:c1]]
        d = d[d > 0]
        if len(d) == 0:
            continue
        z = float(np.median(d))
        p_cam = np.array([(uv[i, 0] - k.cx) / k.fx * z, (uv[i, 1] - k.cy) / k.fy * z, z])
        out[i] = frame.T_world_cam[:3, :3] @ p_cam + frame.T_world_cam[:3, 3]
        ok[i] = True
    return out, ok


def lift_cloud(
    frame: CameraFrame, uv: FloatArray, cloud_m: FloatArray, *, radius_px: float = 1.0, front_m: float = 0.01
) -> tuple[FloatArray, np.ndarray]:
    """Pixels (K, 2) of ``frame`` → world points (K, 3) from an object cloud (N, 3, world) fused from every
    camera: the median of the cloud points that project within ``radius_px`` of the pixel and lie on the
    surface nearest to this camera (within ``front_m`` of the nearest). The wrist camera's close views make
    this less noisy than the fixed camera's own depth. (K,) bool says which pixels had any point."""
    out = np.full((len(uv), 3), np.nan)
    ok = np.zeros(len(uv), bool)
    if len(cloud_m) == 0 or len(uv) == 0:
        return out, ok
    puv, z = project(frame, cloud_m)
    for i, p in enumerate(uv):
        sel = np.flatnonzero((np.abs(puv - p) <= radius_px).all(axis=1) & (z > 0))
        if len(sel) == 0:
            continue
        sel = sel[z[sel] <= z[sel].min() + front_m]
        out[i] = np.median(cloud_m[sel], axis=0)
        ok[i] = True
    return out, ok


def _spread(points_m: FloatArray) -> bool:
    """At least three points, not all on one line (a rigid fit is determined)."""
    return len(points_m) >= 3 and np.linalg.matrix_rank(points_m - points_m.mean(0), tol=1e-3) >= 2


def fit_rigid(
    ref_m: FloatArray,
    now_m: FloatArray,
    weights: FloatArray,
    inlier_m: float,
    *,
    R_prior: FloatArray | None = None,
    prior: float = 0.0,
) -> tuple[FloatArray | None, np.ndarray]:
    """:func:`weighted_rigid_fit` of (K, 3) pairs with one trimming pass: pairs further than ``inlier_m``
    off the first fit are dropped and the fit redone. (None, …) when the pairs do not determine a rigid
    motion; the second value (K,) bool marks the pairs the returned fit used."""
    used = np.ones(len(ref_m), bool)
    if not _spread(ref_m):
        return None, used
    T = weighted_rigid_fit(ref_m, now_m, weights, R_prior=R_prior, prior=prior)
    keep = np.linalg.norm(ref_m @ T[:3, :3].T + T[:3, 3] - now_m, axis=1) < inlier_m
    if not keep.all() and _spread(ref_m[keep]):
        T = weighted_rigid_fit(ref_m[keep], now_m[keep], weights[keep], R_prior=R_prior, prior=prior)
        used = keep
    return T, used


class ReKep(Adapter):
    name = "rekep"

    def __init__(self, config: ReKepConfig = ReKepConfig(), *, tracker: PointTracker | None = None) -> None:
        self.rk = config
        self._tracker_override = tracker
        self._buffer: list[CameraFrame] = []

    # -- hooks -------------------------------------------------------------------------------------------------
    def observe(self, obs: Observation) -> None:
        f = obs.frames.get(self.rk.camera)
        if f is not None:
            self._buffer.append(f)
            self._buffer = self._buffer[-300:]  # 30 s at 10 Hz: longer than any model call

    def begin(self, result: SemanticResult, obs: Observation) -> None:
        snap = result.snapshot
        frame = snap.obs.frames.get(self.rk.camera)
        if frame is None or frame.rgb is None:
            raise ConfigError(f"the ReKep baseline tracks keypoints on the {self.rk.camera!r} camera's RGB; enable it")
        self.tracker = self._tracker_override or get_tracker(self.rk.tracker)
        self._T_now_ref = np.eye(4)
        self._region_ref = snap.view.points_m[snap.view.in_region]
        self._centre_ref = snap.view.points_m.mean(0) if len(snap.view.points_m) else np.zeros(3)
        self._T_grasp_ref = np.array(result.verdict.T_world_grasp)
        proposed = self._propose(frame, snap.view.points_m, result.grasp.contacts_world_m)
        self._kp_ref: FloatArray = np.zeros((0, 3)) if proposed is None else proposed[0]
        if proposed is None:
            return
        self.tracker.start(frame.rgb, proposed[1])
        for f in self._buffer:  # catch up with the frames seen while the plan was being made
            if frame.time_s < f.time_s <= _newest(obs) and f.rgb is not None:
                self.tracker.track(f.rgb)
        self._buffer = []

    def adapt(self, obs: Observation, T_pursued: FloatArray | None) -> Adaptation:
        frame = obs.frames.get(self.rk.camera)
        if len(self._kp_ref) == 0:
            return Lost("too few object pixels in the fixed camera to propose keypoints")
        if frame is None or frame.rgb is None:
            return Lost(f"no RGB from the {self.rk.camera!r} camera")
        uv, ok = self.tracker.track(frame.rgb)
        pts = self.loop.current_view(obs).points_m
        now, lifted = lift_cloud(frame, uv, pts)  # a keypoint that left the object has no point: invalid
        valid = ok & lifted
        T, used = self._fit(now, valid)
        if T is not None:
            valid[np.setdiff1d(np.flatnonzero(valid), used)] = False  # off the rigid fit: a wrong track
        self._reseed(frame, pts, valid, T)
        if T is None:
            if self._robot_hides(frame, uv, ~valid, obs):
                return None  # the gripper itself hides the keypoints: keep the last grasp, not a failure
            return Lost(f"only {int(valid.sum())} of {len(valid)} keypoints tracked")
        T = level_small_tilt(T, self._centre_ref, np.deg2rad(self.loop.config.min_tilt_deg))
        self._T_now_ref = T
        region = carry_region(self._region_ref, T, pts, self.loop.config.region_radius_m)
        return Proposal(T @ self._T_grasp_ref, pts, region, 1.0)

    # -- keypoints ---------------------------------------------------------------------------------------------
    def _object_mask(self, frame: CameraFrame) -> NDArray[np.bool_]:
        mask: NDArray[np.bool_] = self.loop.ctx.segmenter.segment(frame, self.loop.object_prompt).mask
        return mask & (frame.depth_m > 0)

    def _propose(
        self, frame: CameraFrame, cloud_m: FloatArray, contacts_m: FloatArray
    ) -> tuple[FloatArray, FloatArray] | None:
        """Reference keypoints on ``frame``: world points (K, 3) and pixels (K, 2); sets how much each
        carries the grasp (``self._weights``). None when the object shows too few pixels."""
        import cv2

        c = self.rk
        mask = self._object_mask(frame)
        inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        cand = inner if inner.sum() >= 3 * c.n_keypoints else mask
        vs, us = np.nonzero(cand)
        if len(us) < c.n_keypoints + 2:
            return None
        uv_all = np.stack([us, vs], axis=1).astype(float)
        p_all, ok = lift(frame, uv_all, mask, 0)
        uv_all, p_all = uv_all[ok], p_all[ok]
        if len(p_all) < c.n_keypoints + 2:
            return None
        gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)  # type: ignore[arg-type]
        trackable = cv2.cornerMinEigenVal(gray, 3)[vs[ok], us[ok]]
        seeds = farthest_point_indices(p_all, c.n_keypoints)
        picked = []
        for s in seeds:  # snap each seed to the most trackable candidate pixel within the radius
            near = np.flatnonzero(np.abs(uv_all - uv_all[s]).max(axis=1) <= c.snap_radius_px)
            best = int(near[np.argmax(trackable[near])])
            if best not in picked:  # two seeds may snap to the same pixel
                picked.append(best)
        contact_idx = []
        for cm in contacts_m:
            d = np.linalg.norm(p_all - cm, axis=1)
            j = int(np.argmin(d))
            if d[j] < c.contact_max_m and j not in picked:
                contact_idx.append(len(picked))
                picked.append(j)
        uv = uv_all[picked]
        kp, lifted = lift_cloud(frame, uv, cloud_m)
        fallback, _ = lift(frame, uv, mask, c.depth_window_px)  # every pixel is on the mask: all lift
        kp[~lifted] = fallback[~lifted]
        # The grasp is bound to the keypoints near it: Gaussian weights in the distance to the grasp centre
        # (the contact keypoints are the nearest), so a deforming object carries the grasp locally.
        d = np.linalg.norm(kp - self._T_grasp_ref[:3, 3], axis=1)
        self._weights = np.exp(-0.5 * (d / c.bind_sigma_m) ** 2)
        self._weights[contact_idx] = 1.0
        return kp, uv

    def _fit(self, now_m: FloatArray, valid: np.ndarray) -> tuple[FloatArray | None, np.ndarray]:
        """The grasp's rigid motion from the valid keypoints, weighted towards those near the contacts,
        with the rotation prior centred on "not turned since the plan"."""
        idx = np.flatnonzero(valid)
        if len(idx) < 3:
            return None, np.zeros(0, np.intp)
        c, w = self.rk, self._weights[idx]
        prior = c.point_sigma_m**2 / (2 * c.rotation_sigma_rad**2) * w.sum()
        T, used = fit_rigid(self._kp_ref[idx], now_m[idx], w, c.inlier_m, R_prior=np.eye(3), prior=prior)
        return (T, idx[used]) if T is not None else (None, np.zeros(0, np.intp))

    def _reseed(self, frame: CameraFrame, cloud_m: FloatArray, valid: np.ndarray, T: FloatArray | None) -> None:
        """Restart lost keypoints where the rigid estimate puts them, if the object is seen there."""
        lost = np.flatnonzero(~valid)
        if len(lost) == 0:
            return
        if T is None:
            self.tracker.drop(lost)
            return
        pred = self._kp_ref[lost] @ T[:3, :3].T + T[:3, 3]
        uv, _ = project(frame, pred)
        seen, lifted = lift_cloud(frame, uv, cloud_m)
        agree = lifted & (np.linalg.norm(np.nan_to_num(seen - pred, nan=np.inf), axis=1) < self.rk.reseed_m)
        self.tracker.drop(lost[~agree])  # a point off the object tracks the background: stop it
        if agree.any():
            self.tracker.reseed(lost[agree], uv[agree])

    def _robot_hides(self, frame: CameraFrame, uv: FloatArray, which: np.ndarray, obs: Observation) -> bool:
        """At least half of the ``which`` keypoints sit on the robot's own pixels: each one's depth lifts onto
        the robot's own shapes at its measured joints (the loop's self-filter)."""
        h, w = frame.depth_m.shape
        px = np.rint(uv[which]).astype(int)
        px = px[(px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)]
        seen = lift_pixels(frame, px)
        seen = seen[np.isfinite(seen).all(axis=1)]
        on_robot = self.loop.self_filter.on_robot(seen, obs.proprio) if obs.proprio is not None else np.zeros(0, bool)
        return bool(which.sum()) and on_robot.sum() * 2 >= which.sum()


def _newest(obs: Observation) -> float:
    return max((f.time_s for f in obs.frames.values()), default=-1.0)
