"""Oriented normals (the encoder's orientation-aware input) and their plumbing through the tracker."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.checkpoint import CHECKPOINT_DIR, Checkpoint, load_checkpoint
from dualmanip.geometric.network import CorrespondenceNet, NetConfig, knn_indices
from dualmanip.geometric.normals import _scatter, estimate_normals, smallest_eigenvectors
from dualmanip.geometric.tracker import GeometricPath
from dualmanip.geometric.transfer import contacts_from_grasp
from dualmanip.geometry import make_T, transform_points


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_closed_form_smallest_eigenvector_matches_eigh(seed):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(64, 10, 3)) * rng.uniform(0.01, 1.0, size=(64, 1, 3))
    C = X.transpose(0, 2, 1) @ X
    v = smallest_eigenvectors(C)
    w = np.linalg.eigh(C)[1][:, :, 0]
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.abs((v * w).sum(axis=1)), 1.0, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_the_neighbourhood_scatter_is_that_of_the_centred_neighbours(seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(50, 3)) * rng.uniform(0.001, 1.0, size=3) + rng.normal(size=3)
    nb = rng.integers(0, len(pts), size=(len(pts), 7))
    X = pts[nb] - pts[nb].mean(axis=1, keepdims=True)
    np.testing.assert_allclose(_scatter(pts, nb), X.transpose(0, 2, 1) @ X, rtol=1e-9, atol=1e-12)


def _cap(n: int = 1500, seed: int = 0) -> np.ndarray:
    """The upper half of a 3 cm sphere at the origin (what a camera above sees)."""
    d = np.random.default_rng(seed).normal(size=(n, 3))
    d[:, 2] = np.abs(d[:, 2])
    return 0.03 * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_normals_of_a_visible_cap_point_outward_toward_the_camera():
    pts = _cap()
    n = estimate_normals(pts, np.array([0.0, 0.0, 1.0]))
    radial = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert np.median((n * radial).sum(axis=1)) > 0.99
    # Seen from below, the same points get the opposite sign: the side that faces the camera.
    n_below = estimate_normals(pts, np.array([0.0, 0.0, -1.0]))
    assert np.median((n_below * radial).sum(axis=1)) < -0.9


def test_per_point_viewpoints_and_given_neighbours_are_honoured():
    pts = _cap(1024)
    vp = np.where(pts[:, :1] > 0, [[1.0, 0, 0.5]], [[-1.0, 0, 0.5]])  # two cameras, each seeing its side
    nb = knn_indices(torch.as_tensor(pts[None]), 16)[0].numpy()
    n = estimate_normals(pts, vp, neighbours=nb)
    np.testing.assert_allclose(n, estimate_normals(pts, vp), atol=1e-9)  # the same 12 nearest either way
    assert ((n * (vp - pts)).sum(axis=1) >= 0).all()
    with pytest.raises(InvalidInputError, match="neighbours"):
        estimate_normals(pts, vp, neighbours=nb[:, :4])
    with pytest.raises(InvalidInputError, match="neighbour indices"):  # the compiled scatter checks no bounds
        estimate_normals(pts, vp, neighbours=np.where(nb == 5, len(pts), nb))


@pytest.mark.parametrize(
    "pts, vp",
    [
        (np.zeros((3, 3)), np.zeros(3)),
        (_cap(), np.zeros((5, 3))),
        (_cap(), np.array([0.0, np.nan, 1.0])),
        (np.where(np.arange(1500)[:, None] == 7, np.nan, _cap()), np.zeros(3)),
    ],
    ids=["too-few-points", "viewpoint-shape", "nan-viewpoint", "nan-point"],
)
def test_bad_normal_input_is_a_typed_error(pts, vp):
    with pytest.raises(InvalidInputError):
        estimate_normals(pts, vp)


def test_the_encoder_takes_normals_only_when_configured_and_reuses_given_neighbours():
    torch.manual_seed(0)
    P = torch.randn(1, 200, 3)
    N = torch.nn.functional.normalize(torch.randn(1, 200, 3), dim=2)
    plain = CorrespondenceNet(NetConfig(width=16, feature_dim=16, knn=8)).eval()
    oriented = CorrespondenceNet(NetConfig(width=16, feature_dim=16, knn=8, normals=True)).eval()
    with torch.no_grad():
        with pytest.raises(InvalidInputError, match="needs normals"):
            oriented.encode(P)
        with pytest.raises(InvalidInputError, match="takes no normals"):
            plain.encode(P, N)
        nb = knn_indices(P, plain.encoder.neighbourhood(200))
        F, g = plain.encode(P)
        F_nb, g_nb = plain.encode(P.expand(3, -1, -1), neighbours=nb)  # one graph for a batch of hypotheses
        assert torch.allclose(F_nb, F.expand(3, -1, -1), atol=1e-6) and torch.allclose(g_nb[0], g[0], atol=1e-6)
        F_o, _ = oriented.encode(P, N)
        F_flip, _ = oriented.encode(P, -N)
        assert not torch.allclose(F_o, F_flip, atol=1e-3)  # the normals' sign reaches the features


def test_a_normals_checkpoint_needs_viewpoints_and_routes_to_fallback_without_them():
    block = load_checkpoint(CHECKPOINT_DIR / "block_fish.pt")
    torch.manual_seed(0)
    net = CorrespondenceNet(NetConfig(width=16, feature_dim=16, knn=8, normals=True)).eval()
    ck = Checkpoint(block.object, net, block.template, 0, {}, {}, {})
    path = GeometricPath(ck, seed=0)
    cloud = transform_points(make_T(np.eye(3), np.array([0.5, 0.0, 0.02])), block.template.points_m)
    camera = np.array([0.5, 0.0, 1.0])
    with pytest.raises(InvalidInputError, match="viewpoints"):
        path.engine.correspond(cloud)
    T_grasp = make_T(np.diag([1.0, -1.0, -1.0]), cloud.mean(axis=0))
    path.set_grasp(cloud, T_grasp, contacts_from_grasp(T_grasp, cloud), camera)
    for bad in (None, np.zeros((7, 3))):  # none, or not one per point
        res = path.update(cloud, bad)
        assert not res.ok and "viewpoints" in res.reason and res.confidence == 0.0
    res = path.update(cloud, np.broadcast_to(camera, cloud.shape))
    assert res.contacts_world_m is not None and np.isfinite(res.contacts_world_m).all()


def test_a_neighbourhood_of_one_repeated_point_faces_its_camera():
    """A sparse cloud resampled with repeats to the network's point count: some points' neighbours are all
    copies of the point, which has no normal. Found as a NaN warning in the snake's loop (seen from above while
    lifted, a few dozen points)."""
    rng = np.random.default_rng(0)
    pts = np.repeat(rng.uniform(-0.05, 0.05, (8, 3)), 16, axis=0)
    camera = np.array([0.0, 0.0, 1.0])
    with np.errstate(all="raise"):
        n = estimate_normals(pts, camera)
    assert np.isfinite(n).all()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
    toward = (camera - pts) / np.linalg.norm(camera - pts, axis=1, keepdims=True)
    np.testing.assert_allclose(n, toward, atol=1e-9)
