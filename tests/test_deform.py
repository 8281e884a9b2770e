"""The embedded deformation graph (geometric/deform.py): rigid and bending motions are followed, colour pins a
slide along a uniform tube, bad input is a typed error."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.deform import DeformationGraph, DeformConfig, chromaticity
from dualmanip.sim.geometry import make_T, transform_points

LENGTH_M, RADIUS_M = 0.4, 0.0135  # the snake's


def _tube(n: int = 1024, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (n, 3) and outward normals of a straight tube along x, and each point's arc length s (n,)."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(-LENGTH_M / 2, LENGTH_M / 2, n)
    a = rng.uniform(0, 2 * np.pi, n)
    normals = np.stack([np.zeros(n), np.cos(a), np.sin(a)], axis=1)
    return np.stack([s, np.zeros(n), np.zeros(n)], axis=1) + RADIUS_M * normals, normals, s


def _bend(points: np.ndarray, s: np.ndarray, curvature: float) -> np.ndarray:
    """The tube bent into a circular arc in the x-y plane (curvature 1/m), arc length kept."""
    theta = s * curvature
    r = 1.0 / curvature - points[:, 1]  # the offset across the tube shrinks or grows the local radius
    return np.stack([r * np.sin(theta), 1.0 / curvature - r * np.cos(theta), points[:, 2]], axis=1)


def _bands(s: np.ndarray) -> np.ndarray:
    """Alternating green and yellow bands, 3.1 cm each (the snake's segments), as 8-bit colours."""
    green = (np.floor(s / 0.031).astype(int) % 2) == 0
    return np.where(green[:, None], [50, 150, 40], [240, 215, 50]).astype(np.uint8)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_a_rigid_motion_is_followed_exactly_from_perfect_correspondences(seed):
    V, N, _ = _tube(seed=seed)
    graph = DeformationGraph(V, N, DeformConfig(iterations=4))
    graph.set_rigid(np.eye(4))
    anchors = graph.anchor(V[:2])
    np.testing.assert_allclose(graph.place(anchors), V[:2], atol=1e-12)  # anchoring is exact
    rng = np.random.default_rng(seed)
    T = make_T(Rotation.from_rotvec(rng.uniform(-0.15, 0.15, 3)).as_matrix(), rng.uniform(-0.02, 0.02, 3))
    P = transform_points(T, V)
    graph.track(P, N @ T[:3, :3].T, V, np.ones(len(V)), None)
    assert np.linalg.norm(graph.place(anchors) - P[:2], axis=1).max() < 1e-3
    assert graph.residual_m(P) < 1e-3


def test_a_bend_is_followed_with_the_arc_length_kept():
    V, N, s = _tube()
    bent = _bend(V, s, curvature=4.0)  # a quarter-metre radius: the 40 cm tube turns through 92 degrees
    graph = DeformationGraph(V, N, DeformConfig())
    graph.set_rigid(np.eye(4))
    probes = np.argsort(np.abs(s - np.array([[-0.15], [0.0], [0.15]])), axis=1)[:, 0]
    anchors = graph.anchor(V[probes])
    for _ in range(4):  # the bend arrives over a few frames, as at 10 Hz
        graph.track(bent, None, V, np.ones(len(V)), None)
    err = np.linalg.norm(graph.place(anchors) - bent[probes], axis=1)
    assert err.max() < 0.005, err  # measured 0.1, 0.9 and 1.1 mm


def test_colour_pins_a_slide_that_the_correspondences_and_the_surface_cannot():
    """A uniform tube gives the surface term nothing along its axis; correspondences that slid 2 cm pull
    the fit along with them. The grasp frame's colour bands pull it back."""
    V, N, s = _tube()
    moved = V + np.array([0.02, 0.0, 0.0])  # the tube slid 2 cm along its axis
    # The correspondences say nothing moved (the network's slide): each observed point's canonical coordinate is
    # where it is, not where its material was (2 cm back).
    canonical = moved
    colours = _bands(s)
    errors = {}
    for use_colour in (False, True):
        graph = DeformationGraph(V, N, DeformConfig(w_correspondence=0.2, w_colour=10.0, iterations=6))
        graph.set_rigid(np.eye(4))
        graph.capture_colour(V, chromaticity(colours))  # the grasp frame: the template where it is
        anchors = graph.anchor(V[:50])
        graph.track(moved, N, canonical, np.ones(len(V)), chromaticity(colours) if use_colour else None)
        errors[use_colour] = float(np.median(np.linalg.norm(graph.place(anchors) - moved[:50], axis=1)))
    assert errors[False] > 0.015  # depth only: the slide stays
    assert errors[True] < 0.5 * errors[False], errors  # measured 6.1 mm against 20.0


def test_chromaticity_divides_out_brightness():
    rgb = np.array([[50, 150, 40], [240, 215, 50]], np.uint8)
    dim = (rgb * 0.6).astype(np.uint8)
    np.testing.assert_allclose(chromaticity(dim), chromaticity(rgb), atol=0.01)
    assert np.linalg.norm(chromaticity(rgb)[0] - chromaticity(rgb)[1]) > 0.2  # green and yellow stay apart


@pytest.mark.parametrize(
    "cloud", [np.zeros((0, 3)), np.full((100, 3), np.nan), np.zeros((100, 2))], ids=["empty", "nan", "2d"]
)
def test_bad_clouds_are_typed_errors(cloud):
    V, N, _ = _tube(256)
    graph = DeformationGraph(V, N, replace(DeformConfig(), nodes=12))
    graph.set_rigid(np.eye(4))
    with pytest.raises(InvalidInputError):
        graph.track(cloud, None, V[: len(cloud)], np.ones(len(cloud)), None)
