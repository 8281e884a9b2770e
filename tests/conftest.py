import os
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
# The suite never reads or writes a user's own objects and checkpoints: a private user directory.
os.environ["DUALMANIP_HOME"] = tempfile.mkdtemp(prefix="dualmanip-test-home-")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

# A fixed latency profile for `--latency modelled` in tests: costs rounded from one measurement, so test
# episodes do not change when the shipped profile is re-measured.
TEST_PROFILE = Path(__file__).parent / "golden" / "latency_profile_test.json"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


def down_grasp(x: float, y: float, z: float, yaw_rad: float = 0.0) -> np.ndarray:
    """TCP pose pointing straight down (approach -z world), closing axis rotated by ``yaw_rad``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    y_axis = np.array([-s, c, 0.0])
    z_axis = np.array([0.0, 0.0, -1.0])
    T[:3, :3] = np.stack([np.cross(y_axis, z_axis), y_axis, z_axis], axis=1)
    T[:3, 3] = [x, y, z]
    return T
