"""The sequences ``corr-eval`` and the per-stage latency score on: the object alone (the robot at home), its
source frame with the oracle grasp's contacts, then every camera frame through the setting's change, with
the contacts' ground truth (simulator truth: material coordinates) at each target frame."""

from __future__ import annotations

import functools
import hashlib
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dualmanip.cell import CAMERAS
from dualmanip.errors import InvalidInputError
from dualmanip.geometric.transfer import contact_indices_from_grasp
from dualmanip.geometry import transform_points
from dualmanip.sim.cameras import CameraRig
from dualmanip.sim.depth_noise import StereoDepthNoise
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.material import MaterialMap

TARGET_TIMES_S = {"static": (1.0, 2.0), "single-change": (8.0, 9.5), "continuous": (2.0, 4.0, 6.0, 8.0)}
SINGLE_CHANGE_AT_S = 6.0  # the single change of a sequence starts here; its target frames come after it


@dataclass(frozen=True)
class Frame:
    noisy_m: np.ndarray  # (N, 3) observed object points
    clean_m: np.ndarray  # (N, 3) the same pixels without sensor noise
    viewpoints_m: np.ndarray  # (N, 3) the position of the camera that saw each point (a robot knows its cameras)
    rgb: np.ndarray | None = None  # (N, 3) uint8 each point's colour (its pixel in the colour image)


@dataclass(frozen=True)
class Sequence:
    seed: int
    source: Frame
    T_world_grasp: np.ndarray
    contacts_m: np.ndarray  # (2, 3) on the source cloud
    targets: list[Frame]
    truth_m: list[np.ndarray]  # per target (2, 3): where the contacts' material is
    # per target (2, 3): where it would be had no axisymmetric part spun about its own axis since the source
    # (MaterialMap.untwist); the same as truth_m for objects that declare no `axisymmetric_bodies`
    untwisted_m: list[np.ndarray]
    between: list[list[Frame]]  # camera frames between the previous target (or the source) and each target


def _observe(
    rig: CameraRig, env: TaskEnv, mat: MaterialMap, noise: StereoDepthNoise, rng: np.random.Generator
) -> tuple[Frame, np.ndarray]:
    assert env.sim is not None  # called after env.reset()
    noisy, clean, geoms, views, colours = [], [], [], [], []
    for cam in CAMERAS:
        f = rig.render(env.sim.data, cam)
        ids = f.segmentation
        assert ids is not None  # the rig's own frames carry geom ids
        nz = noise.apply(f.depth_m, f.intrinsics.fx, rng)
        v, u = np.nonzero(mat.is_object(ids) & (nz > 0))
        rays = np.stack(
            [(u - f.intrinsics.cx) / f.intrinsics.fx, (v - f.intrinsics.cy) / f.intrinsics.fy, np.ones(len(u))], 1
        )
        clean.append(transform_points(f.T_world_cam, rays * f.depth_m[v, u, None]))
        noisy.append(transform_points(f.T_world_cam, rays * nz[v, u, None]))
        geoms.append(ids[v, u])
        views.append(np.broadcast_to(f.T_world_cam[:3, 3], (len(u), 3)))
        assert f.rgb is not None  # rendered with colour
        colours.append(f.rgb[v, u])
    frame = Frame(np.concatenate(noisy), np.concatenate(clean), np.concatenate(views), np.concatenate(colours))
    return frame, np.concatenate(geoms)


def surface_contacts(
    env: TaskEnv, mat: MaterialMap, T_world_grasp: np.ndarray, rng: np.random.Generator, *, n_surface: int = 20000
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the grasp's pads touch the object's *whole* surface (simulator truth, not the observed cloud):
    world points (2, 3), their rest-shape material coordinates (2, 3) and geoms (2,). From the full geometry
    because one side of a grasp is often unseen in a single frame (the toy's back), which would otherwise
    leave that seed without ground truth."""
    assert env.sim is not None
    rest, geoms = mat.sample_rest_surface(n_surface, rng)
    world = mat.rest_to_world(env.sim.data, rest, geoms)
    lo, hi = contact_indices_from_grasp(T_world_grasp, world)
    return world[[lo, hi]], rest[[lo, hi]], geoms[[lo, hi]]


def make_sequences(
    task: str, setting: str, seeds: range, *, camera_hz: float = 10.0, cache: Path | None = None
) -> list[Sequence]:
    """Episodes of the object alone (robot at home) with every camera frame a tracker would see. ``cache``: a
    folder where each seed's sequence is kept once rendered (keyed by the simulator's code, so a change to a
    scene, a camera or a perturbation renders anew)."""
    out = []
    for seed in seeds:
        path = None if cache is None else Path(cache) / f"{task}_{setting}_{seed}_{camera_hz:g}hz_{_sim_code()}.pkl"
        if path is not None and path.is_file():
            try:
                kept = pickle.loads(path.read_bytes())
                if kept is not None:
                    out.append(kept)
                continue
            except Exception:  # a truncated or foreign file: render it again
                path.unlink(missing_ok=True)
        seq = _sequence(task, setting, seed, camera_hz)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_bytes(pickle.dumps(seq))
            tmp.replace(path)
        if seq is not None:
            out.append(seq)
    return out


@functools.cache
def _sim_code() -> str:
    """A hash of the simulator's and this module's source: what a rendered sequence depends on."""
    import dualmanip.sim as sim_pkg

    h = hashlib.sha256()
    for f in sorted(Path(sim_pkg.__file__).parent.rglob("*.py")) + [Path(__file__)]:
        h.update(f.read_bytes())
    return h.hexdigest()[:10]


def _sequence(task: str, setting: str, seed: int, camera_hz: float) -> Sequence | None:
    """One seed's sequence (None: the oracle's grasp closes on no part of the object)."""
    noise = StereoDepthNoise()
    env = TaskEnv(task, setting, EnvConfig(render=False))
    env.reset(seed)
    assert env.sim is not None  # reset() built it
    # The robot stays at home: the change comes on the clock (a continuous path from its start_s)
    env.perturber.start_at(env.plan.start_s if setting == "continuous" else SINGLE_CHANGE_AT_S)
    obj = env.task.catalogue().get(env.task.active_object)
    mat = MaterialMap(env.sim.model, obj)
    rng = np.random.default_rng([seed, 7])
    with CameraRig(env.sim.model, shadows=False) as rig:
        src, _ = _observe(rig, env, mat, noise, rng)
        T_grasp = env.task.oracle_grasp(env.task_state())
        try:
            contacts, X, contact_geoms = surface_contacts(env, mat, T_grasp, np.random.default_rng([seed, 11]))
        except InvalidInputError:
            env.close()
            return None  # the oracle's grasp closes on no part of the object: nothing to score
        R_ref = mat.geom_rotations(env.sim.data, contact_geoms)
        targets, truths, untwisted, between = [], [], [], []
        frames: list[Frame] = []
        period = 1.0 / camera_hz
        next_frame = period
        for t_s in TARGET_TIMES_S[setting]:
            while env.sim.time_s < t_s - 1e-9:
                env.step(None)
                if env.sim.time_s >= next_frame - 1e-9 and env.sim.time_s < t_s - 1e-9:
                    next_frame += period
                    f_mid, _ = _observe(rig, env, mat, noise, rng)
                    if len(f_mid.noisy_m) >= 64:
                        frames.append(f_mid)
            frame, _ = _observe(rig, env, mat, noise, rng)
            if len(frame.noisy_m) < 64:
                continue
            targets.append(frame)
            truths.append(mat.rest_to_world(env.sim.data, X, contact_geoms))
            untwisted.append(mat.untwist(env.sim.data, truths[-1], contact_geoms, R_ref))
            between.append(frames)
            frames = []
    env.close()
    return Sequence(seed, src, T_grasp, contacts, targets, truths, untwisted, between)
