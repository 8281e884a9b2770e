"""`dualmanip latency`: adaptation latency of the geometric path (segmented cloud → reconstructed grasp),
median / p95, split by stage. Frames come from a rendered episode of the object under the setting's
perturbation, so the clouds are realistic (noise, partial views, motion)."""

from __future__ import annotations

import time

import numpy as np

from dualmanip.geometric.checkpoint import Checkpoint
from dualmanip.geometric.evaluate import make_sequences
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig

STAGES = ("preprocess", "normalise", "encoder", "sinkhorn", "rigid", "transfer", "reconstruction", "total")


def measure(
    ck: Checkpoint, task: str, setting: str = "continuous", *, updates: int = 20, seed: int = 2000, threads: int = 2
) -> dict[str, object]:
    seqs = [s for s in make_sequences(task, setting, range(seed, seed + 3)) if s.targets]
    if not seqs:
        raise RuntimeError(f"no visible frames of {task}'s object to time")
    path = GeometricPath(ck, TrackerConfig(threads=threads))
    frames = [f.noisy_m for s in seqs for f in s.targets]
    path.set_grasp(seqs[0].source.noisy_m, seqs[0].T_world_grasp, seqs[0].contacts_m)
    for f in frames[:3]:  # warm-up: allocator and thread pools
        path.update(f)
    timings: dict[str, list[float]] = {k: [] for k in STAGES}
    wall = []
    for i in range(updates):
        f = frames[i % len(frames)]
        t0 = time.perf_counter()
        res = path.update(f)
        wall.append(1e3 * (time.perf_counter() - t0))
        for k in STAGES:
            if k in res.timings_ms:
                timings[k].append(res.timings_ms[k])

    def summary(v: list[float]) -> dict[str, float]:
        return (
            {"median_ms": round(float(np.median(v)), 2), "p95_ms": round(float(np.percentile(v, 95)), 2)} if v else {}
        )

    return {
        "task": task,
        "object": ck.object,
        "setting": setting,
        "updates": updates,
        "points": path.cfg.preprocess.n_points,
        "template_points": len(ck.template.points_m),
        "torch_threads": threads,
        "adaptation_latency": summary(wall),
        "stages": {k: summary(v) for k, v in timings.items() if v},
    }
