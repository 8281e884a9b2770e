"""geometric/roll.py: a pinch about a round part may turn about the part's axis."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dualmanip.geometric.roll import RoundnessConfig, fit_tube, pinch_about_axis, roll_to_source

R_M = 0.0135  # the snake's radius
CFG = RoundnessConfig()
X = np.array([1.0, 0.0, 0.0])
Y = np.array([0.0, 1.0, 0.0])
CENTRE = np.array([0.0, 0.0, R_M])  # a tube lying along x on a table at z = 0


def _tube(n: int = 4000, arc_deg: float = 360.0, seed: int = 0) -> np.ndarray:
    """Points on the tube (radius R_M, 6 cm long) covering ``arc_deg`` of its circumference."""
    rng = np.random.default_rng(seed)
    a = np.radians(rng.uniform(0, arc_deg, n))
    return CENTRE + np.stack([rng.uniform(-0.03, 0.03, n), R_M * np.cos(a), R_M * np.sin(a)], axis=1)


def _on_tube(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return CENTRE + np.array([0.0, R_M * np.cos(a), R_M * np.sin(a)])


# A pinch from above: a chord 6 mm over the axis, its contacts at different heights (read off a cloud seen from above).
PINCH = np.stack([_on_tube(200.0), _on_tube(10.0)])


def test_a_whole_tube_is_found_about_its_own_axis_and_a_box_a_plate_or_a_wrong_axis_are_not():
    tube = fit_tube(_tube(), PINCH, X, CFG)
    assert tube is not None
    np.testing.assert_allclose(tube.centre_m[1:], CENTRE[1:], atol=2e-4)  # the axis, not the chord's midpoint
    assert abs(tube.radius_m - R_M) < 2e-4
    rng = np.random.default_rng(1)
    box = rng.uniform(-1, 1, (4000, 3)) * [0.03, R_M, R_M]
    box[np.arange(4000), rng.integers(1, 3, 4000)] = rng.choice([-R_M, R_M], 4000)  # on its four long faces
    level = np.array([[0.0, -R_M, 0.0], [0.0, R_M, 0.0]])
    assert fit_tube(box, level, X, CFG) is None  # a square section
    assert fit_tube(_tube(arc_deg=180.0), PINCH, X, CFG) is None  # half a tube: a curved plate, not all round
    assert fit_tube(_tube(), PINCH, np.array([0.0, 0.0, 1.0]), CFG) is None  # a slice along the tube is no circle
    assert fit_tube(_tube(), CENTRE + (PINCH - CENTRE) * 2.0, X, CFG) is None  # contacts off the surface


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000), st.floats(-179.0, 179.0))
def test_a_rolled_pinch_is_turned_back_onto_the_source_pinch(seed, roll_deg):
    # The tube moved and rolled: the tracked contacts rolled with its material; turning them back about its axis
    # brings them to where the source pinch sat about the tube, relative to the source closing axis.
    rng = np.random.default_rng(seed)
    source = pinch_about_axis(PINCH, CENTRE, X, Y)
    assert source is not None
    rolled = CENTRE + (PINCH - CENTRE) @ Rotation.from_rotvec(np.radians(roll_deg) * X).as_matrix().T
    M = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
    t = rng.normal(scale=0.05, size=3)
    moved = rolled @ M.T + t
    out = roll_to_source(moved, CENTRE @ M.T + t, M @ X, M @ Y, source)
    np.testing.assert_allclose(out, PINCH @ M.T + t, atol=1e-9)
    axis_pt = CENTRE @ M.T + t
    dist = lambda p: np.linalg.norm(np.cross(p - axis_pt, M @ X), axis=1)  # noqa: E731
    np.testing.assert_allclose(dist(out), dist(moved), atol=1e-12)  # each keeps its distance from the axis


def test_no_turn_without_roll_or_with_the_closing_axis_along_the_tube():
    source = pinch_about_axis(PINCH, CENTRE, X, Y)
    np.testing.assert_allclose(roll_to_source(PINCH, CENTRE, X, Y, source), PINCH, atol=1e-15)
    assert pinch_about_axis(PINCH, CENTRE, X, X) is None
    np.testing.assert_allclose(roll_to_source(PINCH, CENTRE, X, X, source), PINCH)
