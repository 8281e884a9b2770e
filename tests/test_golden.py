"""Golden outputs of every shipped correspondence checkpoint (regression of the network's numbers).

Regenerate after retraining (and say so in the commit):
    .venv/bin/python -m dualmanip.geometric.golden --write
"""

import numpy as np
import pytest

from dualmanip.geometric.checkpoint import CHECKPOINT_DIR, load_checkpoint
from dualmanip.geometric.golden import GOLDEN_DIR, T_KNOWN, run_golden
from dualmanip.sim.geometry import rotation_angle_rad

SHIPPED = sorted(CHECKPOINT_DIR.glob("*.pt"))


def test_checkpoints_are_shipped():
    assert SHIPPED, "no correspondence checkpoints in src/dualmanip/assets/checkpoints"


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_checkpoint_reproduces_its_golden_output(path):
    golden = GOLDEN_DIR / f"{path.stem}.npz"
    assert golden.exists(), f"no golden output for {path.name}: run python -m dualmanip.geometric.golden --write"
    want = np.load(golden)
    got = run_golden(load_checkpoint(path))
    np.testing.assert_allclose(got["points"], want["points"], atol=1e-9)
    assert np.mean(got["argmax"] == want["argmax"]) > 0.98
    np.testing.assert_allclose(got["T_world_tmpl"], want["T_world_tmpl"], atol=1e-4)


# The toy is nearly front/back symmetric seen from above: from a single cold start the network's best
# heading is the 180-degree twin (measured 179.4 deg off). At run time the tracker keeps one heading from
# frame to frame, so transfer stays consistent, but a cold start cannot tell the two apart. Known weakness.
# The graphics card (1500 steps): from the upper half of a flat board the recovered pose slides 20 mm
# along the board (3.3 deg) — measured, a known weakness of that checkpoint.
KNOWN_BAD = {
    "ultraman_toy": "180-degree front/back ambiguity from a cold start",
    "graphics_card": "flat board: the pose from its upper half slides ~20 mm along the board",
}
RIGID_CASES = [
    pytest.param(p, marks=pytest.mark.xfail(strict=True, reason=KNOWN_BAD[p.stem])) if p.stem in KNOWN_BAD else p
    for p in SHIPPED
]


@pytest.mark.parametrize("path", RIGID_CASES, ids=lambda p: p.stem)
def test_shipped_checkpoint_recovers_a_known_rigid_motion_of_its_template(path):
    # Measured (seen from above, 512 points): block fish 1.5 deg / 0.9 mm, soft snake 5.1 deg / 0.2 mm.
    # The target is 1 deg / 1 mm; these bounds guard against regressions, not that target.
    T = run_golden(load_checkpoint(path))["T_world_tmpl"]
    assert np.rad2deg(rotation_angle_rad(T[:3, :3], T_KNOWN[:3, :3])) < 8.0
    assert np.linalg.norm(T[:3, 3] - T_KNOWN[:3, 3]) < 0.003
