"""Recorded frames through the geometric path, timed or profiled (``dualmanip frames``).

The sequences of ``corr-eval`` (the object alone, every camera frame through a change; cached with
``--cache``) are replayed through the tracker twice: once to warm up (compiled kernels, allocator, thread
pools), then timed, each update just after the machine's reference workload, so revisions compare as
*ratios* on a shared, noisy machine. The transferred contacts of every frame can be saved (``.npy``) to
check that two revisions agree frame by frame; ``profile`` prints a cProfile of the second pass instead.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dualmanip.geometric.checkpoint import Checkpoint
from dualmanip.geometric.evaluation import object_kind
from dualmanip.geometric.evaluation.latency import reference_workload
from dualmanip.geometric.evaluation.sequences import Sequence
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig


@dataclass(frozen=True)
class Replay:
    contacts_m: np.ndarray  # (frames, 6): each frame's two contacts (NaN where none)
    update_ms: np.ndarray  # (frames,) each update's wall time
    reference_ms: np.ndarray  # (frames,) the reference workload just before it
    stages_ms: dict[str, np.ndarray]

    def summary(self) -> dict[str, object]:
        shown = ("preprocess", "encoder", "sinkhorn", "rigid", "transfer", "reconstruction")
        return {
            "frames": len(self.update_ms),
            "update_median_ms": round(float(np.median(self.update_ms)), 3),
            "reference_median_ms": round(float(np.median(self.reference_ms)), 3),
            "ratio_median": round(float(np.median(self.update_ms / self.reference_ms)), 3),
            "stages_median_ms": {k: round(float(np.median(v)), 3) for k, v in self.stages_ms.items() if k in shown},
        }


def _pass(path: GeometricPath, seqs: list[Sequence], reference: object | None) -> Replay:
    contacts, ms, refs = [], [], []
    stages: dict[str, list[float]] = {}
    for seq in seqs:
        path.reset()
        path.set_grasp(seq.source.noisy_m, seq.T_world_grasp, seq.contacts_m, seq.source.viewpoints_m, seq.source.rgb)
        for f in [f for b, t in zip(seq.between, seq.targets, strict=True) for f in [*b, t]]:
            t0 = time.perf_counter()
            if reference is not None:
                reference()  # type: ignore[operator]
            t1 = time.perf_counter()
            r = path.update(f.noisy_m, f.viewpoints_m, f.rgb)
            ms.append(1e3 * (time.perf_counter() - t1))
            refs.append(1e3 * (t1 - t0))
            for k, v in r.timings_ms.items():
                stages.setdefault(k, []).append(v)
            contacts.append(np.full(6, np.nan) if r.contacts_world_m is None else np.ravel(r.contacts_world_m))
    return Replay(np.array(contacts), np.array(ms), np.array(refs), {k: np.array(v) for k, v in stages.items()})


def replay(ck: Checkpoint, seqs: list[Sequence], config: TrackerConfig = TrackerConfig()) -> Replay:
    """Every frame of ``seqs`` through a tracker for ``ck``: a warm-up pass, then the timed one."""
    path = GeometricPath(ck, config, kind=object_kind(ck))
    ref = reference_workload()
    ref()
    _pass(path, seqs, None)
    return _pass(path, seqs, ref)


def profile(ck: Checkpoint, seqs: list[Sequence], config: TrackerConfig = TrackerConfig(), *, rows: int = 35) -> str:
    """A cProfile (by own time) of the second pass over ``seqs``."""
    path = GeometricPath(ck, config, kind=object_kind(ck))
    _pass(path, seqs, None)
    prof = cProfile.Profile()
    prof.enable()
    _pass(path, seqs, None)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(rows)
    return out.getvalue()


def save_contacts(result: Replay, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, result.contacts_m)
    return path
