"""Throw-away dev analysis of session 16: candidate routing signals for the toy's part-rigid read-out on its dev
episodes (seeds 100-131), printed beside each target frame's worse contact error (mm) and confidence, worst and
best frames first. `cov` is the share of the grasped part's template points that have an observed point within
5 mm under the refined pose; `part_kept` the points the part's refinement kept; `n` the distinct observed points.

    MUJOCO_GL=egl python results/dm_s16/dev_support.py single-change

Episodes are rendered and cached by results/dm_s14_scoring/dev_variant.py (/tmp/dm_s13).
"""

from __future__ import annotations

import importlib.util
import sys
import types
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
orig = GeometricPath._rigid_pose


def rigid_pose(self, corr, *, fresh=False):
    if self.refiner is None:
        return orig(self, corr, fresh=fresh)
    start = corr.T_world_norm
    if self._refine_tracked and not fresh and self._refined_offset is not None:
        start = corr.T_world_norm @ self._refined_offset
    w = self.refiner.fit(start, corr.points_m)
    f = self.part.fit(w, corr.points_m) if self.part is not None else w
    sel = (self.part.mask[w.nearest] & (w.nearest_m <= 0.005)).sum() if self.part is not None else 0
    # part coverage: template part points with an observed point within 5 mm under the final pose
    tp = transform_points(f.T_world_norm, self.refiner.points[self.part.mask]) if self.part is not None else None
    cov = float((KDTree(np.ascontiguousarray(corr.points_m)).query(tp)[0] < 0.005).mean()) if tp is not None else 1.0
    self._stat = dict(
        part_kept=f.n_kept, near_part=int(sel), cov=cov, rms=f.rms_m, n=len(np.unique(corr.points_m, axis=0))
    )
    self._refined_offset = np.linalg.inv(corr.T_world_norm) @ f.T_world_norm
    return f.T_world_norm, f.rms_m


path._rigid_pose = types.MethodType(rigid_pose, path)
rows = []
for seq in [s for f in (100, 108, 116, 124) for s in dv.episodes(setting, f)]:
    it = track(path, seq)
    for (r, _), truth in zip(it, seq.truth_m, strict=True):
        e = float(np.max(np.linalg.norm(r.contacts_world_m - truth, axis=1))) * 1e3
        rows.append((seq.seed, e, r.confidence, path._stat))
for s, e, c, st in sorted(rows, key=lambda x: -x[1])[:12] + sorted(rows, key=lambda x: -x[1])[-5:]:
    print(s, round(e, 1), round(c, 2), {k: round(v, 3) if isinstance(v, float) else v for k, v in st.items()})
