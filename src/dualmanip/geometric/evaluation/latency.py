"""`dualmanip latency`: adaptation latency of the geometric path (segmented cloud → reconstructed grasp),
median / p95, split by stage. Frames come from a rendered episode of the object under the setting's
perturbation, so the clouds are realistic (noise, partial views, motion).

On a shared machine the same code's wall time varies by 1.5-2x from one hour to the next. So the report also
times a fixed reference workload (:func:`reference_workload`: the frame's heaviest kinds of work on fixed data)
just before each update, and gives the latency as a ratio to it (``latency_per_reference``). When a run's
``reference_ms`` is above a quiet run's, the machine was busy. Two revisions are compared by the ratio, or,
better, in one process (two trackers in lockstep)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from pykdtree.kdtree import KDTree

from dualmanip.geometric.checkpoint import Checkpoint
from dualmanip.geometric.evaluation import object_kind
from dualmanip.geometric.evaluation.sequences import make_sequences
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig


def reference_workload() -> Callable[[], None]:
    """A fixed piece of work like a frame's heaviest (a 1024 x 1024 score product and its exponential, a few
    mat-vecs with it, a 1024-point k-d tree query), on fixed data: its wall time measures how fast the machine
    is running now, not the code under test. Medians on this 2-core machine: 4.5-5.3 ms on a busy day (2026-12-17,
    when the block fish's updates took 23-28 ms), 2.5-3.0 ms on a quiet one (2026-12-17: 13.7-15.2 ms)."""
    g = torch.Generator().manual_seed(0)
    F_obs = torch.nn.functional.normalize(torch.randn(1, 1024, 64, generator=g), dim=2) * 20.0
    F_ref = torch.nn.functional.normalize(torch.randn(1, 1024, 64, generator=g), dim=2)
    pts = np.random.default_rng(0).uniform(-0.1, 0.1, (1024, 3))
    v = torch.ones(1, 1024, 1)

    def run() -> None:
        with torch.no_grad():
            K = torch.bmm(F_obs, F_ref.transpose(1, 2)).sub_(20.0).exp2_()
            u = v
            for _ in range(5):
                u = torch.bmm(K, u).add_(1e-9).reciprocal_()
        KDTree(pts).query(pts, k=8)

    return run


STAGES = ("preprocess", "normalise", "encoder", "sinkhorn", "rigid", "transfer", "reconstruction", "total")


def measure(
    ck: Checkpoint,
    task: str,
    setting: str = "continuous",
    *,
    updates: int = 20,
    seed: int = 2000,
    threads: int = 2,
    tracker: TrackerConfig | None = None,
    cache: Path | None = None,
) -> dict[str, object]:
    seqs = [s for s in make_sequences(task, setting, range(seed, seed + 3), cache=cache) if s.targets]
    if not seqs:
        raise RuntimeError(f"no visible frames of {task}'s object to time")
    base = tracker or TrackerConfig()
    cfg = replace(base, correspondence=replace(base.correspondence, threads=threads))
    path = GeometricPath(ck, cfg, kind=object_kind(ck))
    timings: dict[str, list[float]] = {k: [] for k in STAGES}
    wall: list[float] = []
    reference: list[float] = []  # the reference workload's wall time just before each timed update
    reference_run = reference_workload()
    reference_run()  # warm-up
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
            reference_run()
            t1 = time.perf_counter()
            res = path.update(f.noisy_m, f.viewpoints_m, f.rgb)
            wall.append(1e3 * (time.perf_counter() - t1))
            reference.append(1e3 * (t1 - t0))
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
        "points": path.cfg.correspondence.preprocess.n_points,
        "template_points": len(ck.template.points_m),
        "torch_threads": threads,
        "adaptation_latency": summary(wall),
        # The machine's speed during the run (see the module's docstring) and each update's latency over the
        # reference timed just before it (median)
        "reference_ms": summary(reference),
        "latency_per_reference": round(float(np.median(np.array(wall) / np.array(reference))), 2) if wall else None,
        "stages": {k: summary(v) for k, v in timings.items() if v},
    }
