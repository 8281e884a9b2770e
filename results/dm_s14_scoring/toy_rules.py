"""Throw-away dev trace of session 14: each of the toy's contacts on the dev episodes (seeds 100-107), scored by
corr-eval's rule before session 14 (within 15 mm of the cloud: moved onto its nearest observed point) and as
predicted, with the prediction's and the truth's distance to the cloud.

    MUJOCO_GL=egl python results/dm_s14_scoring/toy_rules.py continuous [PART_MARGIN_M]

(the trace in this folder's README: session 13's part margin, 0.03)

The episodes and the tracker loop are `dev_variant.py`'s (this folder).
"""

from __future__ import annotations

import sys

import numpy as np
from dev_variant import predictions
from scipy.spatial import cKDTree

from dualmanip.geometric.evaluate import _snap
from dualmanip.geometric.tracker import TrackerConfig

OLD_RADIUS_M = 0.015  # the rule before session 14


def main() -> None:
    cfg = TrackerConfig(part_margin_m=float(sys.argv[2])) if len(sys.argv) > 2 else TrackerConfig()
    rows = []
    for seed, target, truth, raw in predictions(sys.argv[1], (100,), cfg):
        old = _snap(target, raw, OLD_RADIUS_M)
        tree = cKDTree(target.noisy_m)
        d_pred, d_truth = tree.query(raw)[0], tree.query(truth)[0]
        for k in range(2):
            e_old, e_raw = np.linalg.norm(old[k] - truth[k]), np.linalg.norm(raw[k] - truth[k])
            rows.append((e_old, e_raw))
            print(
                f"{seed} c{k} old rule {1e3 * e_old:5.1f} as predicted {1e3 * e_raw:5.1f} mm | "
                f"prediction to cloud {1e3 * d_pred[k]:5.1f}, truth to cloud {1e3 * d_truth[k]:5.1f} mm"
            )
    a = 1e3 * np.array(rows)
    print(
        f"old rule {np.median(a[:, 0]):.2f} / {np.percentile(a[:, 0], 90):.2f} mm, as predicted "
        f"{np.median(a[:, 1]):.2f} / {np.percentile(a[:, 1], 90):.2f} mm; old rule > 3 mm worse: "
        f"{int((a[:, 0] > a[:, 1] + 3).sum())}, > 3 mm better: {int((a[:, 0] < a[:, 1] - 3).sum())} of {len(a)}"
    )


if __name__ == "__main__":
    main()
