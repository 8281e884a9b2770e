"""Golden outputs of the shipped checkpoints (regression tests of the network's numbers).

For each shipped checkpoint, a fixed input — the object's template moved by a known rigid transform and
seen from above (the upper half of its points) — is run through the geometric path, and the assignment's
per-point argmax and the recovered pose are stored in ``tests/golden/<object>.npz``.

Regenerate after retraining a checkpoint (and say so in the commit):
    .venv/bin/python -m dualmanip.geometric.evaluation.golden --write
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, cast

import numpy as np

from dualmanip.geometric.checkpoint import CHECKPOINT_DIR, Checkpoint, load_checkpoint
from dualmanip.geometric.correspondence import CorrespondenceConfig
from dualmanip.geometric.evaluation import object_kind
from dualmanip.geometric.preprocess import PreprocessConfig
from dualmanip.geometric.template import normalizer
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig
from dualmanip.geometry import make_T, transform_points, yaw_matrix

GOLDEN_DIR = Path(__file__).resolve().parents[4] / "tests" / "golden"
T_KNOWN = make_T(yaw_matrix(0.6), np.array([0.55, -0.1, 0.02]))
CAMERA_M = T_KNOWN[:3, 3] + np.array([0.0, 0.0, 1.0])  # the camera above (a checkpoint that takes normals)


def golden_input(ck: Checkpoint) -> np.ndarray:
    """The template moved by ``T_KNOWN``, keeping the points a camera above would see (z above centre)."""
    pts = ck.template.points_m
    upper = pts[pts[:, 2] >= ck.template.center_m[2] - 0.25 * ck.template.scale_m]
    return transform_points(T_KNOWN, upper)


def run_golden(ck: Checkpoint) -> dict[str, np.ndarray]:
    cfg = TrackerConfig(correspondence=CorrespondenceConfig(preprocess=PreprocessConfig(n_points=512)))
    path = GeometricPath(ck, cfg, kind=object_kind(ck), seed=0)
    corr, _, _ = path.engine.correspond(golden_input(ck), CAMERA_M)
    T_world_tmpl = corr.T_world_norm @ np.linalg.inv(normalizer(ck.template))  # a similarity: not rigid
    return {"argmax": corr.A.argmax(axis=1), "T_world_tmpl": T_world_tmpl, "points": corr.points_m}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="overwrite tests/golden/*.npz from the shipped checkpoints")
    args = ap.parse_args()
    for ck_path in sorted(CHECKPOINT_DIR.glob("*.pt")):
        ck = load_checkpoint(ck_path)
        out = run_golden(ck)
        dst = GOLDEN_DIR / f"{ck_path.stem}.npz"
        if args.write:
            GOLDEN_DIR.mkdir(parents=True, exist_ok=True)
            np.savez(dst, **cast(dict[str, Any], out))  # the stub's allow_pickle: bool swallows **dict
            print(f"wrote {dst}")
        else:
            print(
                ck_path.stem,
                "pose error vs T_KNOWN (mm):",
                1e3 * np.linalg.norm(out["T_world_tmpl"][:3, 3] - T_KNOWN[:3, 3]),
            )


if __name__ == "__main__":
    main()
