# Session 18 diagnosis: every geometric-path update of DualManip episodes (snake-placement, SETTING, seeds A..B-1),
# run from a worktree of each revision with PYTHONPATH=WORKTREE/src:
#     MUJOCO_GL=egl python results/dm_s18/diag/loop_updates.py single-change 0 6
# Per episode: success, updates, deform refits, median confidence, and why frames were refused.
import collections
import sys

import numpy as np

from dualmanip.geometric import tracker as tr
from dualmanip.methods.registry import get_method
from dualmanip.runtime.episode import run_episode
from dualmanip.sim.env import EnvConfig, TaskEnv

log = []
orig = tr.GeometricPath.update


def upd(self, *a, **k):
    r = orig(self, *a, **k)
    log.append((r.ok, r.reason.split(":")[0][:40], "deform_refit" in r.timings_ms, r.confidence))
    return r


tr.GeometricPath.update = upd
setting = sys.argv[1]
tot = collections.Counter()
succ = 0
for seed in range(int(sys.argv[2]), int(sys.argv[3])):
    log.clear()
    env = TaskEnv("snake-placement", setting, EnvConfig())
    m = get_method("dualmanip")
    r = run_episode(env, m, seed)
    env.close()
    succ += r.success
    c = collections.Counter(("ok" if ok else "refused: " + why) for ok, why, _, _ in log)
    refits = sum(f for _, _, f, _ in log)
    conf = np.median([cf for _, _, _, cf in log]) if log else float("nan")
    print(seed, r.success, len(log), "refits", refits, f"conf {conf:.2f}", dict(c), flush=True)
    tot.update(c)
    tot["refits"] += refits
print("success", succ, dict(tot))
