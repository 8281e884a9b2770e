"""How large each task's scene change is at the grasp contacts (``dualmanip change-report``).

Simulator truth, for the benchmark's documentation only (no method sees it). For each seed the robot
stays at home, the oracle's grasp gives the two contacts on the object's surface, and the object's
material points within ``part_radius_m`` of them (on its rest shape) are the *grasped part*. The change
is then run on the clock:

* single-change: from just before the change starts to 0.3 s after it ends;
* continuous: over ``approach_s`` from the path's start (the motion runs from the first approved grasp
  until contact; an approach takes 2–4 s).

Reported per seed: the contacts' displacement (mean of the two), the grasped part's rotation, and its
non-rigid residual — the contacts' distance from where the best rigid motion of the grasped part
(Kabsch on all its points) puts them — with the same residual over the whole part (RMS). A rigid object
has a residual of zero whatever its motion; a bending snake does not.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from dualmanip.geometric.evaluation.sequences import surface_contacts
from dualmanip.geometry import rotation_angle_rad, weighted_rigid_fit
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.material import MaterialMap

CHANGE_AT_S = 1.0


@dataclass(frozen=True)
class ChangeSize:
    task: str
    setting: str
    seed: int
    displacement_m: float  # the contacts' displacement, mean of the two
    rotation_deg: float  # the grasped part's best rigid rotation
    residual_m: float  # the contacts' distance from the part's best rigid motion, mean of the two
    part_residual_m: float  # the same over every point of the grasped part (RMS)
    window_s: tuple[float, float]


def change_size(
    task: str,
    setting: str,
    seed: int,
    *,
    part_radius_m: float = 0.04,
    approach_s: float = 3.0,
    n_surface: int = 6000,
) -> ChangeSize:
    env = TaskEnv(task, setting, EnvConfig(render=False))
    try:
        env.reset(seed)
        sim = env.sim
        assert sim is not None
        obj = env.task.catalogue().get(env.task.active_object)
        mat = MaterialMap(sim.model, obj)
        _, X, geoms = surface_contacts(
            env, mat, env.task.oracle_grasp(env.task_state()), np.random.default_rng([seed, 11])
        )
        rest, rest_geoms = mat.sample_rest_surface(n_surface, np.random.default_rng([seed, 12]))
        near = np.min(np.linalg.norm(rest[:, None] - X[None], axis=2), axis=1) < part_radius_m
        part, part_geoms = rest[near], rest_geoms[near]

        def where() -> tuple[np.ndarray, np.ndarray]:
            return mat.rest_to_world(sim.data, X, geoms), mat.rest_to_world(sim.data, part, part_geoms)

        if setting == "single-change":
            env.perturber.start_at(CHANGE_AT_S)
            _run_until(env, lambda: sim.time_s >= CHANGE_AT_S - 1e-9)
            t0 = sim.time_s
            c0, p0 = where()
            _run_until(env, lambda: env.perturber.finished, limit_s=8.0)
            _run_until(env, lambda: sim.time_s >= env.perturber.ended_at_s + 0.3, limit_s=1.0)  # type: ignore[operator]
        else:
            env.perturber.start_at(CHANGE_AT_S)
            _run_until(env, lambda: sim.time_s >= CHANGE_AT_S - 1e-9)
            t0 = sim.time_s
            c0, p0 = where()
            _run_until(env, lambda: sim.time_s >= t0 + approach_s - 1e-9, limit_s=approach_s + 1)
        c1, p1 = where()
        T = weighted_rigid_fit(p0, p1, np.ones(len(p0)))
        rigid_c = c0 @ T[:3, :3].T + T[:3, 3]
        rigid_p = p0 @ T[:3, :3].T + T[:3, 3]
        return ChangeSize(
            task,
            setting,
            seed,
            float(np.linalg.norm(c1 - c0, axis=1).mean()),
            float(np.rad2deg(rotation_angle_rad(np.eye(3), T[:3, :3]))),
            float(np.linalg.norm(c1 - rigid_c, axis=1).mean()),
            float(np.sqrt(np.mean(np.sum((p1 - rigid_p) ** 2, axis=1)))),
            (round(t0, 3), round(sim.time_s, 3)),
        )
    finally:
        env.close()


def _run_until(env: TaskEnv, done: Callable[[], bool], *, limit_s: float = 30.0) -> None:
    assert env.sim is not None
    t_end = env.sim.time_s + limit_s
    while not done() and env.sim.time_s < t_end:
        env.step(None)


def summary(rows: Sequence[ChangeSize]) -> dict[str, dict[str, float]]:
    """Per (task, setting): the median and p90 over seeds of each figure (mm, degrees)."""
    out: dict[str, dict[str, float]] = {}
    for key in sorted({(r.task, r.setting) for r in rows}):
        sel = [r for r in rows if (r.task, r.setting) == key]
        d: dict[str, float] = {"seeds": float(len(sel))}
        for f, scale in (("displacement_m", 1e3), ("rotation_deg", 1.0), ("residual_m", 1e3), ("part_residual_m", 1e3)):
            v = np.array([getattr(r, f) for r in sel]) * scale
            name = f.replace("_m", "_mm")
            d[f"{name}_median"] = round(float(np.median(v)), 1)
            d[f"{name}_p90"] = round(float(np.percentile(v, 90)), 1)
        out[f"{key[0]} / {key[1]}"] = d
    return out


def to_dicts(rows: Sequence[ChangeSize]) -> list[dict[str, object]]:
    return [asdict(r) for r in rows]
