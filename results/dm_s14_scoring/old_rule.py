"""corr-eval under its scoring rule before session 14 (every prediction within 15 mm of the observed cloud moved
onto the noise-free position of its nearest observed point), for the comparison in this folder's README.

    MUJOCO_GL=egl python results/dm_s14_scoring/old_rule.py block_fish block-placement single-change 3
"""

from __future__ import annotations

import json
import sys

from dualmanip.geometric import evaluate as ev
from dualmanip.geometric.checkpoint import default_path, load_checkpoint

OLD_RADIUS_M = 0.015


def main() -> None:
    obj, task, setting, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    ev._scored = lambda frame, pts: ev._snap(frame, pts, OLD_RADIUS_M)  # type: ignore[assignment]
    print(json.dumps(ev.evaluate(load_checkpoint(default_path(obj)), task, setting, range(1000, 1000 + n)), indent=1))


if __name__ == "__main__":
    main()
