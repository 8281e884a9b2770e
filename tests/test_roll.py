"""geometric/roll.py: a pinch about a round part may turn about the part's axis."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dualmanip.geometric.roll import RoundnessConfig, is_round, roll_to_source

R_M = 0.0135  # the snake's radius
CFG = RoundnessConfig()


def _tube(n: int = 4000, arc_deg: float = 360.0, seed: int = 0) -> np.ndarray:
    """Points on a tube along x (radius R_M, 6 cm long) covering ``arc_deg`` of its circumference."""
    rng = np.random.default_rng(seed)
    a = np.radians(rng.uniform(0, arc_deg, n))
    return np.stack([rng.uniform(-0.03, 0.03, n), R_M * np.cos(a), R_M * np.sin(a)], axis=1)


PINCH = np.array([[0.0, -R_M, 0.0], [0.0, R_M, 0.0]])  # across the tube, level
X = np.array([1.0, 0.0, 0.0])


def test_a_whole_tube_is_round_and_a_box_a_plate_or_a_wrong_axis_are_not():
    assert is_round(_tube(), PINCH, X, CFG)
    rng = np.random.default_rng(1)
    box = rng.uniform(-1, 1, (4000, 3)) * [0.03, R_M, R_M]
    box[np.arange(4000), rng.integers(1, 3, 4000)] = rng.choice([-R_M, R_M], 4000)  # on its four long faces
    assert not is_round(box, PINCH, X, CFG)
    assert not is_round(_tube(arc_deg=180.0), PINCH, X, CFG)  # half a tube: a curved plate, not all round
    assert not is_round(_tube(), PINCH, np.array([0.0, 0.0, 1.0]), CFG)  # a slice along the tube is no circle
    assert not is_round(_tube(), PINCH * 2.0, X, CFG)  # contacts off the surface


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000))
def test_the_turned_pair_keeps_its_midpoint_length_and_axis_offset_and_faces_the_source(seed):
    rng = np.random.default_rng(seed)
    axis = Rotation.random(random_state=seed).apply(X)
    mid = rng.normal(0, 0.1, 3)
    pair = mid + rng.normal(0, 0.02, (2, 3))
    source = rng.normal(size=3)
    out = roll_to_source(pair, axis, source)
    d, e = pair[1] - pair[0], out[1] - out[0]
    assert np.allclose(out.mean(axis=0), pair.mean(axis=0), atol=1e-12)
    assert np.isclose(np.linalg.norm(e), np.linalg.norm(d)) and np.isclose(e @ axis, d @ axis)
    e_perp, s_perp = e - (e @ axis) * axis, source - (source @ axis) * axis
    assert abs(e_perp @ s_perp) > (1 - 1e-9) * np.linalg.norm(e_perp) * np.linalg.norm(s_perp)  # parallel


def test_a_rolled_pinch_turns_back_to_level_and_a_level_one_is_left_alone():
    rolled = Rotation.from_rotvec(np.radians(35.0) * X).apply(PINCH)
    assert np.allclose(roll_to_source(rolled, X, np.array([0.0, 1.0, 0.0])), PINCH, atol=1e-12)
    assert np.allclose(roll_to_source(PINCH, X, np.array([0.0, 1.0, 0.0])), PINCH, atol=1e-15)
    assert np.allclose(roll_to_source(PINCH, X, X), PINCH)  # a source closing along the axis: no turn defined
