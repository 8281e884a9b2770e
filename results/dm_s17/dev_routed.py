"""Throw-away dev analysis of session 17: what the toy's routing passes on. For every target frame of the toy's dev
episodes (seeds 100-131; corr-eval uses 1000 and up) it records whether the tracker passed the frame on
(`TransferResult.ok`), its confidence, its contacts' errors (mm) and the grasped part's coverage (session 16's lead:
the share of the part's template points with an observed point within 5 mm under the refined pose). It prints the
passed frames' errors with the tracker's check of that coverage off (`min_part_coverage=None`: its routing before
session 17), and as a gate at each threshold would leave them (0.15 is the tracker's default since).

    MUJOCO_GL=egl python results/dm_s17/dev_routed.py            # the dev episodes
    MUJOCO_GL=egl python results/dm_s17/dev_routed.py corr-eval  # corr-eval's 8 seeds (1000-1007), to confirm

The dev output (at 9d79e0f, before the check existed) is in dev_routed_9d79e0f.txt.

Episodes are rendered and cached by results/dm_s14_scoring/dev_variant.py (/tmp/dm_s13).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from dualmanip.geometric.checkpoint import default_path, load_checkpoint
from dualmanip.geometric.evaluate import make_sequences, track
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig

_spec = importlib.util.spec_from_file_location(
    "dev_variant", Path(__file__).resolve().parents[1] / "dm_s14_scoring" / "dev_variant.py"
)
assert _spec is not None and _spec.loader is not None
dv = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dv)


def frames(seqs: list) -> list[tuple[int, bool, float, float, np.ndarray]]:
    """(seed, passed, confidence, coverage, contact errors (2,) mm) per target frame."""
    path = GeometricPath(load_checkpoint(default_path("ultraman_toy")), TrackerConfig(min_part_coverage=None))
    rigid_pose = path._rigid_pose  # the tracker's own, wrapped: the pose and what it keeps are unchanged
    cov = [1.0]

    def recorded(corr, *, fresh=False):
        T_world_norm, rms_m = rigid_pose(corr, fresh=fresh)
        cov[0] = 1.0 if path.part is None else path.part.coverage(T_world_norm, corr.points_tree, 0.005)
        return T_world_norm, rms_m

    path._rigid_pose = recorded
    out = []
    for seq in seqs:
        for (r, _), truth in zip(track(path, seq), seq.truth_m, strict=True):
            e = 1e3 * np.linalg.norm(r.contacts_world_m - truth, axis=1)
            out.append((seq.seed, r.ok, r.confidence, cov[0], e))
    return out


def summary(rows, gate: float) -> str:
    passed = [r for r in rows if r[1] and r[3] >= gate]
    e = np.concatenate([r[4] for r in passed]) if passed else np.zeros(0)
    lost_good = sum(1 for r in rows if r[1] and r[3] < gate and r[4].max() < 10)
    worst = sorted({r[0] for r in passed if r[4].max() > 20})
    return (
        f"coverage >= {gate:.2f}: passed {100 * len(passed) / len(rows):.0f} % of {len(rows)} frames, contacts "
        f"{np.median(e):.2f} / {np.percentile(e, 90):.2f} mm, over 2 cm {int((e > 20).sum())} ({100 * np.mean(e > 20):.1f} %)"
        f" from seeds {worst}; good frames (both under 1 cm) gated out: {lost_good}"
    )


for setting in ("single-change", "continuous"):
    if sys.argv[1:] == ["corr-eval"]:
        seqs = [s for s in make_sequences("toy-positioning", setting, range(1000, 1008)) if s.targets]
    else:
        seqs = [s for f in (100, 108, 116, 124) for s in dv.episodes(setting, f)]
    rows = frames(seqs)
    print(setting)
    for gate in (0.0, 0.1, 0.15, 0.2, 0.25):
        print("  " + summary(rows, gate))
    wrong = [r for r in rows if r[1] and r[4].max() > 20]
    for seed, _, c, cv, e in sorted(wrong, key=lambda r: -r[4].max())[:10]:
        print(f"    passed, wrong: seed {seed} confidence {c:.2f} coverage {cv:.3f} errors {np.round(e, 1)}")
