"""The embedded deformation graph (geometric/deform.py): rigid and bending motions are followed, colour pins a
slide along a uniform tube, bad input is a typed error."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.deform import (
    DeformationGraph,
    DeformConfig,
    Observation,
    _Block,
    _normal_equations,
    _PointBlock,
    chromaticity,
)
from dualmanip.geometric.deform_kernels import blend, skin
from dualmanip.geometry import make_T, transform_points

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


def _dense(b: _Block | _PointBlock, K: int) -> tuple[np.ndarray, np.ndarray]:
    """A block's weighted Jacobian (rows, 6K) and residual, written out row by row."""
    if isinstance(b, _PointBlock):  # point i's rows at node q: u_iq [−[a_iq]×, I]
        vals = np.zeros((*b.nodes.shape[:1], 3, b.nodes.shape[1], 6))
        for a in range(3):
            e = np.eye(3)[a]
            vals[:, a, :, :3] = np.cross(b.arm, e) * b.u[..., None]  # d(ω × arm)_a / dω = arm × e_a
            vals[:, a, :, 3 + a] = b.u
        b = _Block(b.nodes, vals, b.r, b.weight)
    G, a, q, _ = b.vals.shape
    J = np.zeros((G, a, 6 * K))
    for i in range(G):
        for k in range(q):
            J[i, :, 6 * b.nodes[i, k] : 6 * b.nodes[i, k] + 6] += b.vals[i, :, k]
    return np.sqrt(b.weight) * J.reshape(G * a, -1), np.sqrt(b.weight) * b.r.ravel()


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000))
def test_the_normal_equations_are_those_of_the_rows_written_out(seed):
    rng = np.random.default_rng(seed)
    K, q = 7, 3
    nodes = lambda n: np.stack([rng.choice(K, q, replace=False) for _ in range(n)])  # noqa: E731
    blocks = [
        _PointBlock(nodes(9), rng.random((9, q)), rng.normal(0, 0.02, (9, q, 3)), rng.normal(0, 0.01, (9, 3)), 0.2),
        _PointBlock(nodes(4), rng.random((4, q)), rng.normal(0, 0.02, (4, q, 3)), rng.normal(0, 0.01, (4, 3)), 10.0),
        _Block(nodes(5), rng.normal(size=(5, 1, q, 6)), rng.normal(size=(5, 1)), 1.0),
        _Block(nodes(6)[:, :2], rng.normal(size=(6, 3, 2, 6)), rng.normal(size=(6, 3)), 3.0),
    ]
    J, r = (np.concatenate(x) for x in zip(*(_dense(b, K) for b in blocks), strict=True))
    H, g = _normal_equations(blocks, K)
    np.testing.assert_allclose(H, J.T @ J, atol=1e-12)
    np.testing.assert_allclose(g, J.T @ r, atol=1e-12)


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
    graph.track(Observation(P, N @ T[:3, :3].T, V, np.ones(len(V)), None))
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
        graph.track(Observation(bent, None, V, np.ones(len(V)), None))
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
        graph.track(Observation(moved, N, canonical, np.ones(len(V)), chromaticity(colours) if use_colour else None))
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
        graph.track(Observation(cloud, None, V[: len(cloud)], np.ones(len(cloud)), None))


@pytest.mark.parametrize("field", ["normals", "canonical_m", "mass", "chroma"])
def test_a_non_finite_or_misshapen_input_beside_the_cloud_is_a_typed_error(field):
    # The compiled kernels do not check bounds: a NaN canonical coordinate's k-d tree query returns an index past
    # the nodes, which must be refused before it reaches them (it crashed the process).
    V, N, s = _tube(256)
    graph = DeformationGraph(V, N, replace(DeformConfig(), nodes=12))
    graph.set_rigid(np.eye(4))
    good = Observation(V, N, V, np.ones(len(V)), chromaticity(_bands(s)))
    for bad in (np.full_like(getattr(good, field), np.nan), getattr(good, field)[:-1]):
        with pytest.raises(InvalidInputError):
            graph.track(replace(good, **{field: bad}))
    graph.track(good)  # the same frame, well-formed


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000))
def test_the_compiled_blend_and_skinning_are_the_linear_blend_written_out(seed):
    rng = np.random.default_rng(seed)
    K, n, k = 9, 40, 4
    R = Rotation.random(K, random_state=seed).as_matrix()
    t, g, centres = (rng.normal(0, 0.1, (K, 3)) for _ in range(3))
    x, normals = rng.normal(0, 0.1, (n, 3)), Rotation.random(n, random_state=seed + 1).apply([0.0, 0.0, 1.0])
    nodes = np.stack([rng.choice(K, k, replace=False) for _ in range(n)])
    w = rng.random((n, k))
    w /= w.sum(axis=1, keepdims=True)
    y, arm = blend(x, nodes, w, R, g, centres)
    want_arm = np.einsum("nkij,nkj->nki", R[nodes], x[:, None, :] - g[nodes])
    np.testing.assert_allclose(arm, want_arm, atol=1e-14)
    np.testing.assert_allclose(y, (w[..., None] * (want_arm + centres[nodes])).sum(axis=1), atol=1e-14)
    V, Nd = skin(x, normals, nodes, w, R, t)
    A = (w[..., None, None] * R[nodes]).sum(axis=1)
    np.testing.assert_allclose(V, np.einsum("nij,nj->ni", A, x) + (w[..., None] * t[nodes]).sum(axis=1), atol=1e-14)
    n_want = np.einsum("nij,nj->ni", A, normals)
    np.testing.assert_allclose(Nd, n_want / np.linalg.norm(n_want, axis=1, keepdims=True), atol=1e-12)


def _snake_scene():
    """The shipped snake checkpoint, its template moved by the golden pose as a camera above sees it, band
    colours by segment (the template's geoms alternate green and yellow) and two contacts on the seen surface."""
    from dualmanip.geometric.checkpoint import CHECKPOINT_DIR, load_checkpoint
    from dualmanip.geometric.evaluation.golden import CAMERA_M, T_KNOWN

    ck = load_checkpoint(CHECKPOINT_DIR / "soft_snake.pt")
    pts = transform_points(T_KNOWN, ck.template.points_m)
    seen = np.einsum("ni,ni->n", ck.template.normals @ T_KNOWN[:3, :3].T, CAMERA_M - pts) > 0
    geoms = ck.template.geom_ids[seen]
    colours = np.where((np.unique(geoms, return_inverse=True)[1] % 2 == 0)[:, None], [50, 150, 40], [240, 215, 50])
    P = pts[seen]
    contacts = P[np.argsort(np.linalg.norm(P - P.mean(axis=0), axis=1))[[0, 40]]]
    return ck, P, colours.astype(np.uint8), contacts, CAMERA_M


@pytest.mark.parametrize("with_colour", [True, False], ids=["colour", "depth-only"])
def test_the_deform_readout_carries_the_contacts_through_a_rigid_motion(with_colour):
    from dualmanip.geometric.readout import ReadOutConfig
    from dualmanip.geometric.tracker import GeometricPath, TrackerConfig
    from dualmanip.geometry import yaw_matrix

    ck, P, colours, contacts, camera = _snake_scene()
    path = GeometricPath(ck, TrackerConfig(readout=ReadOutConfig(name="deform")), seed=0)
    assert path.transfer == "deform" and path.readout.graph is not None  # type: ignore[attr-defined]
    rgb = colours if with_colour else None
    path.set_grasp(P, make_T(np.eye(3), contacts.mean(axis=0)), contacts, camera, rgb)
    centre = P.mean(axis=0)
    moved = np.eye(4)
    for _ in range(3):  # 0.05 rad and 5 mm a frame, as at 10 Hz
        step = make_T(yaw_matrix(0.05), centre - yaw_matrix(0.05) @ centre + np.array([0.005, 0.0, 0.0]))
        moved, centre = step @ moved, centre + np.array([0.005, 0.0, 0.0])
        res = path.update(transform_points(moved, P), camera, rgb)
    assert res.ok and res.contacts_world_m is not None and res.from_template is not None and res.from_template.all()
    err = np.linalg.norm(res.contacts_world_m - transform_points(moved, contacts), axis=1)
    assert err.max() < 0.005, err  # measured 1.5 / 2.0 mm with colour, 0.8 / 0.9 mm depth-only


def test_the_deform_readout_routes_bad_frames_to_fallback():
    from dualmanip.geometric.readout import ReadOutConfig
    from dualmanip.geometric.tracker import GeometricPath, TrackerConfig

    ck, P, colours, contacts, camera = _snake_scene()
    path = GeometricPath(ck, TrackerConfig(readout=ReadOutConfig(name="deform")), seed=0)
    path.set_grasp(P, make_T(np.eye(3), contacts.mean(axis=0)), contacts, camera, colours)
    for cloud, rgb in [(np.full_like(P, np.nan), colours), (P, colours[:10]), (np.zeros((0, 3)), None)]:
        res = path.update(cloud, camera, rgb)
        assert not res.ok and res.confidence == 0.0 and res.reason
    res = path.update(P, camera, colours)  # and the next good frame is fine again
    assert res.ok


def test_the_object_view_carries_each_points_colour_when_every_frame_has_one():
    from types import SimpleNamespace

    from dualmanip.methods.perception import object_view
    from dualmanip.types import CameraFrame, CameraIntrinsics

    rng = np.random.default_rng(0)
    K = CameraIntrinsics(8, 6, 10.0, 10.0, 4.0, 3.0)
    depth = np.where(rng.uniform(size=(6, 8)) < 0.2, 0.0, 1.0).astype(np.float32)  # some pixels without depth
    rgb = rng.integers(0, 255, (6, 8, 3), dtype=np.uint8)
    mask = np.zeros((6, 8), bool)
    mask[1:5, 2:7] = True

    def frame(colour: np.ndarray | None) -> CameraFrame:
        return CameraFrame("c", 0.0, colour, depth, np.zeros((6, 8), np.int32), K, np.eye(4))

    segmenter = SimpleNamespace(segment=lambda f, prompt: SimpleNamespace(mask=mask))
    view = object_view({"a": frame(rgb), "b": frame(rgb)}, segmenter, "obj", None)
    want = rgb[mask & (depth > 0)]
    assert view.colors_rgb is not None and len(view.colors_rgb) == len(view.points_m) == 2 * len(want)
    np.testing.assert_array_equal(view.colors_rgb[: len(want)], want)
    assert object_view({"a": frame(rgb), "b": frame(None)}, segmenter, "obj", None).colors_rgb is None
