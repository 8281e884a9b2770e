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
    timings: dict[str, list[float]] = {k: [] for k in STAGES}
    wall: list[float] = []
    reinitialised = 0
    # Consecutive camera frames of one episode at a time, as the tracker sees them at run time (warm-started
    # from the previous frame); each episode's grasp is anchored on its own source frame.
    for seq in seqs:
        if len(wall) >= updates:
            break
        path.reset()
        path.set_grasp(seq.source.noisy_m, seq.T_world_grasp, seq.contacts_m, seq.source.viewpoints_m, seq.source.rgb)
        frames = [f for between, target in zip(seq.between, seq.targets, strict=True) for f in [*between, target]]
        for f in frames[:3]:  # warm-up: allocator, thread pools and the warm start
            path.update(f.noisy_m, f.viewpoints_m, f.rgb)
        for f in frames[3:]:
            if len(wall) >= updates:
                break
            t0 = time.perf_counter()
            res = path.update(f.noisy_m, f.viewpoints_m, f.rgb)
            wall.append(1e3 * (time.perf_counter() - t0))
            reinitialised += int("reinitialised" in res.timings_ms)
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
        "updates": len(wall),
        "reinitialised": reinitialised,  # updates that searched headings (no usable warm start)
        "points": path.cfg.preprocess.n_points,
        "template_points": len(ck.template.points_m),
        "torch_threads": threads,
        "adaptation_latency": summary(wall),
        "stages": {k: summary(v) for k, v in timings.items() if v},
    }
