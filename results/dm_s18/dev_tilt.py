"""Dev analysis of session 18: does tracking the snake's spin tilt the rebuilt grasp? For each target frame of the
dev episodes (results/dm_s18/dev_snake.py's cache), the angle (deg) between the rebuilt grasp's approach axis and
the source grasp's (straight down), and between its closing axis and the table plane.

    MUJOCO_GL=egl python results/dm_s18/dev_tilt.py TAG
"""

from __future__ import annotations

import sys

import dev_snake as ds  # beside this script: its directory is on the path when it is run as a script
import numpy as np

from dualmanip.geometric.checkpoint import default_path, load_checkpoint
from dualmanip.geometric.evaluate import track
from dualmanip.geometric.tracker import GeometricPath


def main() -> None:
    tag = sys.argv[1]
    path = GeometricPath(load_checkpoint(default_path("soft_snake")))
    for setting in ("single-change", "continuous"):
        approach, closing = [], []
        for seq in ds.episodes(tag, setting):
            for r, _ in track(path, seq):
                if r.T_world_grasp is None:
                    continue
                R = r.T_world_grasp[:3, :3]
                approach.append(np.degrees(np.arccos(np.clip(-R[2, 2], -1, 1))))
                closing.append(np.degrees(np.arcsin(np.clip(abs(R[2, 1]), 0, 1))))
        a, c = np.array(approach), np.array(closing)
        print(
            f"{tag} {setting}: approach off vertical median {np.median(a):.1f} p90 {np.percentile(a, 90):.1f} max "
            f"{a.max():.1f} deg; closing axis out of the table plane median {np.median(c):.1f} p90 "
            f"{np.percentile(c, 90):.1f} deg; {len(a)} grasps"
        )


if __name__ == "__main__":
    main()
