"""Throw-away dev analysis of session 16: candidate routing signals for the toy's part-rigid read-out on its dev
episodes (seeds 100-131), printed beside each target frame's worse contact error (mm) and confidence, worst and
best frames first. `cov` is the share of the grasped part's template points that have an observed point within
5 mm under the refined pose; `rms` the refinement's RMS (m); `n` the distinct observed points.

    MUJOCO_GL=egl python results/dm_s16/dev_support.py single-change

Episodes are rendered and cached by results/dm_s14_scoring/dev_variant.py (/tmp/dm_s13).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
from pykdtree.kdtree import KDTree

from dualmanip.geometric.checkpoint import default_path, load_checkpoint
from dualmanip.geometric.evaluate import track
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig
from dualmanip.sim.geometry import transform_points

_spec = importlib.util.spec_from_file_location(
    "dev_variant", Path(__file__).resolve().parents[1] / "dm_s14_scoring" / "dev_variant.py"
)
assert _spec is not None and _spec.loader is not None
dv = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dv)

setting = sys.argv[1]
path = GeometricPath(load_checkpoint(default_path("ultraman_toy")), TrackerConfig())
rigid_pose = path._rigid_pose  # the tracker's own, wrapped: the pose and what it keeps are unchanged


def recorded(corr, *, fresh=False):
    """The tracker's pose, and beside it the grasped part's coverage under that pose: the share of the part's
    template points with an observed point within 5 mm."""
    T_world_norm, rms_m = rigid_pose(corr, fresh=fresh)
    cov = 1.0
    if path.part is not None:
        part_m = transform_points(T_world_norm, path.refiner.points[path.part.mask])
        cov = float((KDTree(np.ascontiguousarray(corr.points_m)).query(part_m)[0] < 0.005).mean())
    path._stat = dict(cov=cov, rms=rms_m, n=len(np.unique(corr.points_m, axis=0)))
    return T_world_norm, rms_m


path._rigid_pose = recorded
rows = []
for seq in [s for f in (100, 108, 116, 124) for s in dv.episodes(setting, f)]:
    for (r, _), truth in zip(track(path, seq), seq.truth_m, strict=True):
        e = float(np.max(np.linalg.norm(r.contacts_world_m - truth, axis=1))) * 1e3
        rows.append((seq.seed, e, r.confidence, path._stat))
by_error = sorted(rows, key=lambda x: -x[1])
for s, e, c, st in by_error[:12] + by_error[-5:]:
    print(s, round(e, 1), round(c, 2), {k: round(v, 3) if isinstance(v, float) else v for k, v in st.items()})
