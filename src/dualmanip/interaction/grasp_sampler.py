"""Grasp initialisation (paper, "Grasp Initialization"): candidates whose contacts lie in the region mask.

Given the object cloud and the interaction-grounded region mask, a :class:`GraspSampler` proposes
parallel-jaw grasps; candidates with a contact outside the mask are discarded and the best remaining one
becomes the initial grasp ``T_s^g``, its two contacts the anchors for contact transfer.

* ``antipodal`` (:class:`AntipodalSampler`, embedded): point pairs inside each other's friction cones,
  for the 2F-140's stroke, approached preferably from above.
* ``anygrasp`` (:class:`AnyGraspSampler`): the AnyGrasp SDK, as in the paper, for users who have it.

Grasp poses follow the pick primitive: ``T_world_grasp`` is the TCP pose (z = approach, y = closing
axis, origin at the pad centre); ``contacts_world_m`` are ordered -y then +y of that frame.
"""

from __future__ import annotations

import contextlib
import os
import sys
import types
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from dualmanip.errors import ConfigError, InvalidInputError, UnknownNameError
from dualmanip.geometry import pca_normals
from dualmanip.interaction.gripper_model import as_points, between_pads, gripper_boxes, pad_contacts, to_tcp
from dualmanip.robot.pick import PickConfig
from dualmanip.robot.spec import ROBOTIQ_2F140, GripperSpec
from dualmanip.types import FloatArray

ANYGRASP_DIR_ENV = "DUALMANIP_ANYGRASP_DIR"


@dataclass(frozen=True, eq=False)
class GraspCandidate:
    """A proposed grasp: TCP pose (4, 4), its two contacts (2, 3) in the world frame (-y then +y side of
    the grasp frame), the pre-close opening in metres and a score (higher is better)."""

    T_world_grasp: FloatArray
    contacts_world_m: FloatArray
    opening_m: float
    score: float


class GraspSampler(Protocol):
    def sample(
        self, object_points: FloatArray, region_mask: np.ndarray, *, rng: np.random.Generator, n_candidates: int
    ) -> list[GraspCandidate]:
        """Up to ``n_candidates`` grasps on ``object_points`` (N, 3, world) whose contacts are both inside
        ``region_mask`` (N,) bool, best first."""
        ...


def check_region(object_points: FloatArray, region_mask: np.ndarray) -> tuple[FloatArray, np.ndarray]:
    """Validated (N, 3) cloud and (N,) bool mask selecting at least two points, else InvalidInputError."""
    pts = as_points("object_points", object_points)
    mask = np.asarray(region_mask)
    if mask.shape != (len(pts),) or mask.dtype != bool:
        raise InvalidInputError(f"region_mask must be a ({len(pts)},) bool array, got {mask.dtype} {mask.shape}.")
    if mask.sum() < 2:
        raise InvalidInputError(f"region_mask selects {int(mask.sum())} points; a grasp needs two contacts in it.")
    return pts, mask


# -- embedded: antipodal sampling --------------------------------------------------------------------------
def rests_low(object_points_m: FloatArray, table_z_m: float | None, pad_length_m: float) -> bool:
    """The object lies on the table no taller than a pad is long (a block, a lying snake, a flat fan):
    what is not seen of it (a block seen from above shows only its top) reaches down to the table, so the
    pads may go down beside it. A taller object's region (a RAM module's top edge in its stand) is grasped
    no deeper than the region's own low end."""
    if table_z_m is None or not len(object_points_m):
        return False
    return bool(np.percentile(object_points_m[:, 2], 95) - table_z_m < pad_length_m)


@dataclass(frozen=True)
class AntipodalConfig:
    friction_coefficient: float = 0.5
    width_margin_m: float = 0.01  # widest pair = stroke - margin
    min_width_m: float = 0.004
    pre_close_clearance_m: float = 0.015  # per side: opening = width + 2 * clearance (capped at the stroke)
    normal_neighbours: int = 12
    max_region_points: int = 400  # pairs are searched among this many region points (random subset)
    pairs_per_candidate: int = 6  # antipodal pairs drawn per requested candidate
    tilts_per_pair: int = 2  # random tilts about the closing axis, besides the most top-down approach
    max_tilt_rad: float = np.deg2rad(30.0)
    pad_edge_margin_m: float = 0.004  # contacts stay this far inside the pad along the approach
    fingertip_clearance_m: float = 0.005  # fingertips stop this far short of the object's far side
    region_depth_slack_m: float = 0.002  # ... and at most this far past the grounded region's deepest point
    table_z_m: float | None = 0.0  # the support surface the gripper must stay above (None: unknown)
    table_clearance_m: float = 0.004
    dedupe_distance_m: float = 0.008  # candidates closer than this (and < dedupe_angle apart) are one
    dedupe_angle_rad: float = np.deg2rad(15.0)
    collision_tolerance_points: int = 3  # object points tolerated inside the swept gripper
    approach_length_m: float = PickConfig.pregrasp_offset_m  # straight final approach checked against the object
    weights: tuple[float, float, float] = (1.0, 1.0, 1.0)  # antipodality, verticality, centrality


class AntipodalSampler:
    """Antipodal grasps for a parallel-jaw gripper on a point cloud (no model, deterministic per rng).

    Normals come from PCA of each point's k nearest neighbours, oriented away from the object centroid
    (or towards ``camera_world_m`` for a single-view cloud). A pair (p1, p2) is a grasp when the line
    between them lies inside both friction cones (half-angle atan μ) and its width fits the stroke. The
    approach is perpendicular to the closing axis: the most top-down one (world -z projected) and a few
    random tilts about the closing axis. The TCP sits at the contact midpoint, moved along the approach
    as deep as the pads allow while both contacts stay on the pads, the fingertips stay short of the
    object's far side and do not reach past the grounded region. Candidates whose swept gripper would run into the object itself are dropped.
    Score (0-1) = mean of antipodality, verticality of the approach and closeness to the region centroid.
    """

    def __init__(
        self,
        config: AntipodalConfig = AntipodalConfig(),
        *,
        camera_world_m: FloatArray | None = None,
        spec: GripperSpec = ROBOTIQ_2F140,
    ) -> None:
        self.config = config
        self.camera_world_m = None if camera_world_m is None else np.asarray(camera_world_m, float)
        self.spec = spec

    def sample(
        self, object_points: FloatArray, region_mask: np.ndarray, *, rng: np.random.Generator, n_candidates: int = 16
    ) -> list[GraspCandidate]:
        c, g = self.config, self.spec
        pts, mask = check_region(object_points, region_mask)
        normals = pca_normals(pts, c.normal_neighbours, toward_m=self.camera_world_m, outward=True)
        region = np.flatnonzero(mask)
        if len(region) > c.max_region_points:
            region = np.sort(rng.choice(region, c.max_region_points, replace=False))
        P, N = pts[region], normals[region]
        d = P[None, :, :] - P[:, None, :]  # d[i, j] = p_j - p_i
        width = np.linalg.norm(d, axis=2)
        u = d / np.maximum(width, 1e-12)[..., None]
        cos1 = -np.einsum("ijk,ik->ij", u, N)  # closing direction at p_i vs its inward normal
        cos2 = np.einsum("ijk,jk->ij", u, N)  # at p_j the pad pushes along -u; inward normal is -n_j
        cone = np.cos(np.arctan(c.friction_coefficient))
        ok = (cos1 >= cone) & (cos2 >= cone) & (width >= c.min_width_m) & (width <= g.stroke_m - c.width_margin_m)
        ok &= np.triu(np.ones_like(ok), 1)  # each unordered pair once
        if c.table_z_m is not None:
            # Even straight from above, the pads reach (pad half length - edge margin) below the contacts and
            # the finger tips a little further: contacts lower than that cannot be grasped above the table.
            tip_m = max(b.hi[2] for b in gripper_boxes(g.stroke_m, g).values())
            lowest_m = c.table_z_m + c.table_clearance_m + tip_m - (g.pad_length_m / 2 - c.pad_edge_margin_m)
            high = P[:, 2] >= lowest_m
            ok &= high[:, None] & high[None, :]
        ii, jj = np.nonzero(ok)
        if ii.size == 0:
            return []
        region_pts = pts[mask]  # once: the centroid, the scale and every pose's depth limit use it
        whole = rests_low(pts, c.table_z_m, g.pad_length_m)
        centroid = region_pts.mean(axis=0)
        scale = max(float(np.sqrt(((region_pts - centroid) ** 2).sum(axis=1).mean())), 0.01)
        w = np.asarray(c.weights, float)
        # Draw pairs in proportion to a pre-score (the score of their most top-down approach), so the few
        # poses built are mostly the promising ones; a level closing axis allows a vertical approach.
        antipodality = (np.minimum(cos1[ii, jj], cos2[ii, jj]) - cone) / (1.0 - cone)
        level = np.sqrt(np.clip(1.0 - u[ii, jj, 2] ** 2, 0.0, 1.0))
        central = np.exp(-np.linalg.norm((P[ii] + P[jj]) / 2 - centroid, axis=1) / scale)
        prescore = (w[0] * antipodality + w[1] * level + w[2] * central) / w.sum()
        n_pairs = min(ii.size, max(1, c.pairs_per_candidate * n_candidates))
        weight = prescore**4 + 1e-12
        pick = np.sort(rng.choice(ii.size, n_pairs, replace=False, p=weight / weight.sum()))
        ii, jj, antipodality = ii[pick], jj[pick], antipodality[pick]
        tilts = rng.uniform(-c.max_tilt_rad, c.max_tilt_rad, size=(n_pairs, c.tilts_per_pair))

        out: list[GraspCandidate] = []
        for k in range(n_pairs):
            p1, p2 = P[ii[k]], P[jj[k]]
            for tilt in (0.0, *tilts[k]):
                opening = min(g.stroke_m, float(width[ii[k], jj[k]]) + 2 * c.pre_close_clearance_m)
                T = self._pose(pts, p1, p2, float(tilt), opening, region_pts, whole=whole)
                if T is None or self._hits_object(T, pts, opening):
                    continue
                verticality = max(0.0, -float(T[2, 2]))
                centrality = float(np.exp(-np.linalg.norm((p1 + p2) / 2 - centroid) / scale))
                score = float(w @ [antipodality[k], verticality, centrality] / w.sum())
                contacts = np.stack([p1, p2]) if (p2 - p1) @ T[:3, 1] > 0 else np.stack([p2, p1])
                out.append(GraspCandidate(T, contacts, opening, score))
        return _dedupe(sorted(out, key=lambda g_: -g_.score), n_candidates, c.dedupe_distance_m, c.dedupe_angle_rad)

    def _pose(
        self,
        pts: FloatArray,
        p1: FloatArray,
        p2: FloatArray,
        tilt_rad: float,
        opening_m: float,
        region_pts: FloatArray | None = None,
        *,
        whole: bool = False,  # the region rests low (rests_low): bounded by the table, not its own low end
    ) -> FloatArray | None:
        c, g = self.config, self.spec
        y = (p2 - p1) / np.linalg.norm(p2 - p1)
        mid = (p1 + p2) / 2
        down = np.array([0.0, 0.0, -1.0])
        z = down - (down @ y) * y  # the most top-down approach perpendicular to the closing axis
        if np.linalg.norm(z) < 1e-3:  # vertical closing axis: approach horizontally, away from the robot base
            z = np.array([mid[0], mid[1], 0.0]) - (np.array([mid[0], mid[1], 0.0]) @ y) * y
            if np.linalg.norm(z) < 1e-6:
                z = np.cross(y, [1.0, 0.0, 0.0])
        z /= np.linalg.norm(z)
        if tilt_rad:
            z = np.cos(tilt_rad) * z + np.sin(tilt_rad) * np.cross(y, z)  # Rodrigues about y (z ⟂ y)
        T = np.eye(4)
        T[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
        T[:3, 3] = mid
        # How deep may the TCP go past the contact midpoint: the contacts stay on the pads, and the
        # fingertips stop short of the object's far side (usually the table under it).
        hz = g.pad_length_m / 2
        local = to_tcp(T, pts)
        half_width = float(np.linalg.norm(p2 - p1)) / 2
        window = (np.abs(local[:, 0]) <= g.pad_width_m / 2) & (np.abs(local[:, 1]) <= half_width + 0.01)
        far = float(local[window, 2].max()) if window.any() else 0.0
        if whole and c.table_z_m is not None and z[2] < -0.2:
            # A low object's far side reaches down to the table, seen or not (see rests_low).
            far = max(far, (float(mid[2]) - c.table_z_m) / -float(z[2]))
        limit = hz - c.pad_edge_margin_m
        if limit <= 0:
            return None
        deepest = far - hz - c.fingertip_clearance_m
        if region_pts is not None and len(region_pts) and not whole:
            # ... and no deeper than the grounded region reaches: the pads close on the region, not on what
            # lies beyond it (a RAM module's top edge, not its whole face)
            loc_r = to_tcp(T, region_pts)
            win_r = (np.abs(loc_r[:, 0]) <= g.pad_width_m / 2) & (np.abs(loc_r[:, 1]) <= half_width + 0.01)
            if win_r.any():
                reach = float(np.percentile(loc_r[win_r, 2], 90))  # depth noise scatters a few points deeper
                deepest = min(deepest, reach - hz + c.region_depth_slack_m)
        depth = float(np.clip(deepest, -limit, limit))
        T[:3, 3] = mid + depth * z
        if c.table_z_m is not None:  # raise the TCP (contacts permitting) until the whole gripper clears the table
            lowest = float((self._corners(opening_m) @ T[:3, :3].T + T[:3, 3])[:, 2].min())
            need = c.table_z_m + c.table_clearance_m - lowest
            if need > 0:
                if z[2] > -0.2:
                    return None  # a near-horizontal approach cannot back out of the table
                depth -= need / -z[2]
                if depth < -limit:
                    return None
                T[:3, 3] = mid + depth * z
        return T

    def _corners(self, opening_m: float) -> FloatArray:
        """Corners of every gripper part, open and closed: the lowest one bounds the whole closing motion."""
        boxes = [*gripper_boxes(opening_m, self.spec).values(), *gripper_boxes(0.0, self.spec).values()]
        return np.concatenate([b.corners() for b in boxes])

    def _hits_object(self, T: FloatArray, pts: FloatArray, opening: float) -> bool:
        """Would the open gripper, on its straight approach, run into the object itself?"""
        local = to_tcp(T, pts)
        hit = np.zeros(len(pts), dtype=bool)
        for box in gripper_boxes(opening, self.spec).values():
            hit |= box.shifted([0.0, 0.0, -self.config.approach_length_m]).span(box).contains(local)
        return int(hit.sum()) > self.config.collision_tolerance_points or not between_pads(local, opening).any()


def lever_m(candidate: GraspCandidate, centre_world_m: FloatArray) -> float:
    """The arm by which an object's weight turns it in the pads of ``candidate``: the horizontal offset of
    its centre (``centre_world_m``, e.g. its seen points' centroid) from the contacts' midpoint, across
    the closing axis (gravity's torque about that axis is weight x lever; the pads' friction holds a few
    centimetres of it)."""
    r = np.asarray(centre_world_m, float) - candidate.contacts_world_m.mean(axis=0)
    return abs(float(np.cross(r, [0.0, 0.0, 1.0]) @ candidate.T_world_grasp[:3, 1]))


def _dedupe(cands: list[GraspCandidate], n: int, dist_m: float, angle_rad: float) -> list[GraspCandidate]:
    kept: list[GraspCandidate] = []
    for cand in cands:
        if len(kept) == n:
            break
        same = False
        for k in kept:
            if np.linalg.norm(cand.T_world_grasp[:3, 3] - k.T_world_grasp[:3, 3]) < dist_m:
                # Compare rotations modulo the 180° twin: closing axes (±) and approach axes.
                cz = float(cand.T_world_grasp[:3, 2] @ k.T_world_grasp[:3, 2])
                cy = abs(float(cand.T_world_grasp[:3, 1] @ k.T_world_grasp[:3, 1]))
                if cz > np.cos(angle_rad) and cy > np.cos(angle_rad):
                    same = True
                    break
        if not same:
            kept.append(cand)
    return kept


# -- real backend: the AnyGrasp SDK ------------------------------------------------------------------------
_ANYGRASP_HELP = (
    "The 'anygrasp' sampler needs the AnyGrasp SDK (https://github.com/graspnet/anygrasp_sdk): install "
    "MinkowskiEngine, graspnetAPI and the SDK's pointnet2 ops, copy the gsnet.so and lib_cxx.so built for "
    "your Python version and your license/ folder into one directory, put the detection checkpoint there "
    f"(checkpoint_detection.tar or log/checkpoint_detection.tar), and set {ANYGRASP_DIR_ENV} to that "
    "directory. Without it, use the embedded 'antipodal' sampler."
)


class AnyGraspSampler:
    """AnyGrasp (Fang et al., T-RO 2023) behind the :class:`GraspSampler` interface.

    The SDK is loaded from ``sdk_dir`` (default: ``$DUALMANIP_ANYGRASP_DIR``). AnyGrasp expects clouds in
    a camera frame (z forward); pass ``T_world_cam`` of the camera the cloud came from. Its grasps
    (graspnetAPI convention: x = approach, y = closing, centre ``depth`` short of the fingertips) are
    converted to TCP poses whose fingertips sit where AnyGrasp's do, their contacts found on the cloud,
    and candidates with a contact outside the region mask are discarded, as in the paper. ``detector``
    injects an already-built AnyGrasp object (or a stand-in with the same ``get_grasp``)."""

    def __init__(
        self,
        *,
        sdk_dir: str | os.PathLike[str] | None = None,
        T_world_cam: FloatArray | None = None,
        detector: Any = None,
        max_gripper_width_m: float = 0.1,  # the SDK's own ceiling
        gripper_height_m: float = 0.03,
        top_down_grasp: bool = False,
        collision_detection: bool = True,
        spec: GripperSpec = ROBOTIQ_2F140,
    ) -> None:
        self.T_world_cam = np.eye(4) if T_world_cam is None else np.asarray(T_world_cam, float)
        self.collision_detection = collision_detection
        self.spec = spec
        if detector is None:
            cfgs = types.SimpleNamespace(
                max_gripper_width=max(0.0, min(0.1, max_gripper_width_m)),
                gripper_height=gripper_height_m,
                top_down_grasp=top_down_grasp,
                debug=False,
            )
            detector = load_anygrasp(sdk_dir, cfgs)
        self.detector = detector

    def sample(
        self, object_points: FloatArray, region_mask: np.ndarray, *, rng: np.random.Generator, n_candidates: int = 16
    ) -> list[GraspCandidate]:
        """AnyGrasp is deterministic; ``rng`` is accepted for the interface and unused."""
        pts, mask = check_region(object_points, region_mask)
        T_cam_world = np.linalg.inv(self.T_world_cam)
        pts_cam = (pts @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]).astype(np.float32)
        colors = np.full_like(pts_cam, 0.5)
        lo, hi = pts_cam.min(axis=0) - 0.05, pts_cam.max(axis=0) + 0.05
        lims = [float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]), float(lo[2]), float(hi[2])]
        result = self.detector.get_grasp(
            pts_cam, colors, lims=lims, apply_object_mask=True, dense_grasp=False,
            collision_detection=self.collision_detection,
        )  # fmt: skip
        gg = result[0] if isinstance(result, tuple) else result
        if gg is None or len(gg) == 0:
            return []
        gg = gg.nms().sort_by_score()
        return candidates_from_graspnet(
            np.asarray(gg.translations), np.asarray(gg.rotation_matrices), np.asarray(gg.depths),
            np.asarray(gg.scores), object_points_world=pts, region_mask=mask, T_world_frame=self.T_world_cam,
            n_candidates=n_candidates, spec=self.spec,
        )  # fmt: skip


def candidates_from_graspnet(
    translations: FloatArray,
    rotations: FloatArray,
    depths: FloatArray,
    scores: FloatArray,
    *,
    object_points_world: FloatArray,
    region_mask: np.ndarray,
    T_world_frame: FloatArray,
    n_candidates: int,
    spec: GripperSpec = ROBOTIQ_2F140,
) -> list[GraspCandidate]:
    """Convert graspnetAPI grasps (K,3) / (K,3,3) / (K,) / (K,) given in ``T_world_frame`` to TCP-pose
    candidates, keeping only those whose two pad contacts on the cloud are inside the region mask."""
    out: list[GraspCandidate] = []
    R_wf, t_wf = T_world_frame[:3, :3], T_world_frame[:3, 3]
    for t, R, depth, score in zip(translations, rotations, depths, scores, strict=True):
        R_g = R_wf @ np.asarray(R, float)
        x_g, y_g, z_g = R_g[:, 0], R_g[:, 1], R_g[:, 2]
        T = np.eye(4)
        T[:3, :3] = np.stack([-z_g, y_g, x_g], axis=1)  # ours: z = approach (their x), y = closing (their y)
        # Their fingertips are `depth` past the centre; put ours there too (TCP = pad centre).
        T[:3, 3] = R_wf @ np.asarray(t, float) + t_wf + (float(depth) - spec.pad_length_m / 2) * x_g
        idx = pad_contacts(T, spec.stroke_m, object_points_world, spec)
        if idx is None or idx[0] == idx[1] or not (region_mask[idx[0]] and region_mask[idx[1]]):
            continue  # the paper: candidates with contacts outside the mask are discarded
        contacts = object_points_world[list(idx)]
        width = float(np.linalg.norm(contacts[1] - contacts[0]))
        if width > spec.stroke_m:
            continue
        out.append(GraspCandidate(T, contacts, min(spec.stroke_m, width + 0.03), float(score)))
    out.sort(key=lambda c: -c.score)
    return out[:n_candidates]


@contextlib.contextmanager
def _in_directory(path: Path) -> Iterator[None]:
    # The SDK's demos run from the folder holding license/; loading does the same.
    old = Path.cwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


def load_anygrasp(sdk_dir: str | os.PathLike[str] | None, cfgs: types.SimpleNamespace) -> Any:
    """Build and load AnyGrasp from the SDK folder, or raise :class:`ConfigError` saying what is missing."""
    raw = sdk_dir if sdk_dir is not None else os.environ.get(ANYGRASP_DIR_ENV)
    if not raw:
        raise ConfigError(f"{ANYGRASP_DIR_ENV} is not set. {_ANYGRASP_HELP}")
    root = Path(raw).expanduser()
    if not root.is_dir():
        raise ConfigError(f"AnyGrasp SDK folder {root} does not exist. {_ANYGRASP_HELP}")
    options = (root / "checkpoint_detection.tar", root / "log" / "checkpoint_detection.tar")
    ckpt = next((p for p in options if p.is_file()), None)
    if ckpt is None:
        raise ConfigError(f"no AnyGrasp checkpoint (checkpoint_detection.tar) under {root}. {_ANYGRASP_HELP}")
    if not (root / "license").is_dir():
        raise ConfigError(f"no AnyGrasp license/ folder under {root}. {_ANYGRASP_HELP}")
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    try:
        from gsnet import AnyGrasp
    except ImportError as e:  # the SDK, or one of its compiled dependencies, is absent
        raise ConfigError(f"cannot import the AnyGrasp SDK (gsnet) from {root}: {e}. {_ANYGRASP_HELP}") from e
    cfgs.checkpoint_path = str(ckpt)
    with _in_directory(root):
        detector = AnyGrasp(cfgs)
        detector.load_net()
    return detector


# -- registry ----------------------------------------------------------------------------------------------
SamplerName = Literal["antipodal", "anygrasp"]
GRASP_SAMPLERS: dict[str, Callable[..., GraspSampler]] = {"antipodal": AntipodalSampler, "anygrasp": AnyGraspSampler}


def get_grasp_sampler(name: str, **kwargs: Any) -> GraspSampler:
    """A grasp sampler by name (``antipodal``, ``anygrasp``); keyword arguments go to its constructor."""
    if name not in GRASP_SAMPLERS:
        raise UnknownNameError("grasp sampler", name, GRASP_SAMPLERS)
    return GRASP_SAMPLERS[name](**kwargs)
