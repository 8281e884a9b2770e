"""Throw-away harness of session 17: record the continuous frames of one object (seeds 2000-2002, as `dualmanip
latency` uses) to /tmp/s17/rec_OBJ.pkl, for `prof.py`.

    MUJOCO_GL=egl python results/dm_s17/harness/rec.py snake snake-placement
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

from dualmanip.geometric.evaluate import make_sequences

obj, task = sys.argv[1], sys.argv[2]
seqs = [s for s in make_sequences(task, "continuous", range(2000, 2003)) if s.targets]
out = Path("/tmp/s17") / f"rec_{obj}.pkl"
out.parent.mkdir(exist_ok=True)
out.write_bytes(pickle.dumps(seqs))
print(len(seqs), sum(len(s.targets) + sum(len(b) for b in s.between) for s in seqs))
