"""Geometric path pieces with known answers: Sinkhorn, Procrustes, losses, transfer, reconstruction."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.correspondence import CorrespondenceConfig
from dualmanip.geometric.evaluation.references import transfer_contacts
from dualmanip.geometric.network import CorrespondenceNet, CorrOutput, NetConfig, weighted_procrustes
from dualmanip.geometric.preprocess import EmptyCloudError, PreprocessConfig, prepare_cloud
from dualmanip.geometric.readout import ReadOutConfig, RigidConfig
from dualmanip.geometric.sinkhorn import log_sinkhorn, scaling_sinkhorn
from dualmanip.geometric.training.losses import LossWeights, View, chamfer, project, total_loss, view_losses
from dualmanip.geometric.training.samples import template_edges
from dualmanip.geometric.transfer import contacts_from_grasp, make_source_grasp, reconstruct_grasp


@pytest.mark.parametrize("fn", [log_sinkhorn, scaling_sinkhorn])
def test_sinkhorn_marginals_hold(fn):
    torch.manual_seed(0)
    n, m = 200, 150
    A = fn(torch.randn(2, n, m) * 5, torch.tensor(0.5), 200)
    # Dustbin form: every row and column carries at most unit mass, and the augmented marginals are met.
    assert torch.all(A.sum(2) <= 1 + 1e-4) and torch.all(A.sum(1) <= 1 + 1e-4)
    B = fn(torch.randn(2, n, m) * 5, torch.tensor(0.0), 200, balanced=True)
    torch.testing.assert_close(B.sum(2), torch.ones(2, n), atol=1e-3, rtol=0)
    torch.testing.assert_close(B.sum(1), torch.full((2, m), n / m), atol=1e-3, rtol=0)


def test_log_and_scaling_forms_agree():
    torch.manual_seed(1)
    s = torch.randn(1, 64, 80) * 8
    torch.testing.assert_close(
        log_sinkhorn(s, torch.tensor(1.0), 50), scaling_sinkhorn(s, torch.tensor(1.0), 50), atol=1e-5, rtol=1e-4
    )


@pytest.mark.parametrize("dustbin", [1.0, 25.0])  # under and over the score bound 1 / temperature (20)
def test_factored_inference_assignment_is_the_dense_one(dustbin):
    """`assign_scaled` (the tracker's: fixed shift, never forming A) gives the same A, the same row sums and the
    same row-normalised products as the dense scaling form."""
    torch.manual_seed(2)
    net = CorrespondenceNet(NetConfig()).eval()
    with torch.no_grad():
        net.dustbin.fill_(dustbin)
        F_obs = torch.nn.functional.normalize(torch.randn(2, 90, 64), dim=2)
        F_ref = torch.nn.functional.normalize(torch.randn(2, 70, 64), dim=2)
        dense = net.assign(F_obs, F_ref, log_domain=False, iterations=7)
        sk = net.assign_scaled(F_obs, net.inference_reference(F_ref), iterations=7)
        P = torch.randn(2, 70, 6)
        AP, mass = sk.normalised_products(P)
        torch.testing.assert_close(mass, dense.sum(2), atol=1e-6, rtol=1e-4)
        torch.testing.assert_close(AP, (dense / dense.sum(2, keepdim=True)) @ P, atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(sk.dense(), dense, atol=1e-7, rtol=1e-4)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000))
def test_weighted_procrustes_recovers_a_rigid_transform(seed):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(100, 3))
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(size=3)
    dst = src @ R.T + t
    R_est, t_est = weighted_procrustes(
        torch.tensor(src[None]), torch.tensor(dst[None]), torch.ones(1, 100, dtype=torch.float64)
    )
    angle = np.rad2deg(Rotation.from_matrix(R_est[0].numpy() @ R.T).magnitude())
    assert angle < 1e-6 and np.allclose(t_est[0].numpy(), t, atol=1e-9)


def _perfect(n: int = 64):
    """A CorrOutput and View that agree exactly (identity correspondence, no deformation)."""
    torch.manual_seed(0)
    P = torch.randn(1, n, 3) * 0.3
    K = torch.tensor([[[200.0, 0, 160], [0, 200, 120], [0, 0, 1]]])
    T = torch.eye(4).unsqueeze(0)
    T[0, 2, 3] = 3.0
    uv = project(P, K, T)
    A = torch.eye(n).unsqueeze(0)
    out = CorrOutput(
        A, A.sum(2), P.clone(), torch.eye(3)[None], torch.zeros(1, 3), torch.zeros_like(P), P.clone(), P.clone()
    )
    kp = torch.arange(0, n, 8)
    normals = torch.nn.functional.normalize(torch.randn_like(P), dim=2)
    view = View(P, P.clone(), K, T, uv, torch.zeros(1, 240, 320), uv.clone(), 320.0, kp, uv[:, kp].clone(), normals)
    pairs = torch.stack([torch.arange(n), torch.arange(n)], 1).unsqueeze(0)
    return out, view, pairs, P, template_edges(P[0], k=4)


def test_each_loss_term_is_zero_on_a_perfect_prediction_and_positive_otherwise():
    out, view, pairs, P, edges = _perfect()
    w = LossWeights()
    terms = view_losses(out, view, P, edges, w)
    for name, value in terms.items():
        # cdist's matmul form leaves ~1e-5 of rounding in distances between identical points
        assert float(value) == pytest.approx(0.0, abs=1e-4 if name in ("cd", "fill") else 1e-6), name
    loss, logs = total_loss(out, out, view, view, pairs, P, edges, w)
    assert float(loss) == pytest.approx(0.0, abs=1e-3) and logs["pair"] == pytest.approx(0.0, abs=1e-9)
    bad_delta = torch.randn_like(P) * 0.05
    wrong = {
        "three_d": out._replace(X=out.X + 0.05),
        "canon": out._replace(Z=out.Z + 0.05),
        "deform": out._replace(delta=bad_delta),
        "arap": out._replace(delta=bad_delta),
        "cd": out._replace(X=out.X * 1.5),
        "kp": out._replace(P_hat=out.P_hat + 0.05),
        "rep": out._replace(X=out.X + 0.05),
        "collapse": out._replace(A=torch.zeros_like(out.A).index_fill_(2, torch.tensor([0]), 1.0)),
    }
    for name, o in wrong.items():
        assert float(view_losses(o, view, P, edges, w)[name]) > 0, name
    bad_mask = view._replace(mask_dist=torch.ones(1, 240, 320) * 5)
    assert float(view_losses(out, bad_mask, P, edges, w)["mask"]) > 0
    bad_fill = view._replace(mask_uv=view.mask_uv + 30)
    assert float(view_losses(out, bad_fill, P, edges, w)["fill"]) > 0
    _, logs = total_loss(out, out._replace(Z=out.Z + 0.1), view, view, pairs, P, edges, w)
    assert logs["pair"] > 0
    assert float(chamfer(P, P + 0.1)) > 0


def test_a_tiny_network_overfits_one_pair():
    out, view, pairs, P, edges = _perfect(96)
    torch.manual_seed(0)
    net = CorrespondenceNet(NetConfig(width=32, feature_dim=32, knn=8, train_iterations=8))
    obs = P @ torch.tensor(Rotation.from_euler("z", 20, degrees=True).as_matrix(), dtype=torch.float32).T
    v = view._replace(P=obs, Z_gt=P)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    w = LossWeights()
    losses = []
    for _ in range(150):
        o = net(P, obs)
        loss, _ = total_loss(o, o, v, v, pairs, P, edges, w)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 10


def test_the_encoder_is_permutation_equivariant():
    # Point order carries no information: permuting the cloud permutes its features and leaves the global
    # feature as it is.
    torch.manual_seed(0)
    net = CorrespondenceNet(NetConfig(width=16, feature_dim=16, knn=8)).eval()
    P = torch.randn(1, 200, 3)
    perm = torch.randperm(200)
    with torch.no_grad():
        F, g = net.encode(P)
        Fp, gp = net.encode(P[:, perm])
    assert torch.allclose(Fp, F[:, perm], atol=1e-5)
    assert torch.allclose(gp, g, atol=1e-5)


def test_transfer_returns_the_right_contacts_on_a_known_correspondence():
    rng = np.random.default_rng(0)
    m = 50
    perm_s, perm_t = rng.permutation(m), rng.permutation(m)
    A_s, A_t = np.eye(m)[perm_s], np.eye(m)[perm_t]  # row i of A_s: source point i ↔ template perm_s[i]
    P_s = rng.normal(size=(m, 3))
    rows = A_s[[3, 17]]
    j, cos = transfer_contacts(rows, A_t)
    assert list(perm_t[j]) == list(perm_s[[3, 17]])
    np.testing.assert_allclose(cos, 1.0)
    assert P_s.shape == (m, 3)


def test_grasp_reconstruction_follows_rigid_motion_of_the_contacts():
    T_s = np.eye(4)
    T_s[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    T_s[:3, 3] = [0.5, 0.0, 0.03]
    contacts = np.array([[0.5, -0.02, 0.025], [0.5, 0.02, 0.025]])
    src = make_source_grasp(T_s, contacts)
    R = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    t = np.array([0.05, -0.1, 0.0])
    T_t = reconstruct_grasp(src, contacts @ R.T + t)
    np.testing.assert_allclose(T_t[:3, :3], R @ T_s[:3, :3], atol=1e-9)
    np.testing.assert_allclose(T_t[:3, 3], R @ T_s[:3, 3] + t, atol=1e-9)
    with pytest.raises(InvalidInputError, match="coincide"):
        reconstruct_grasp(src, np.zeros((2, 3)))


def test_contacts_from_grasp_picks_the_outermost_points_between_the_pads():
    rng = np.random.default_rng(0)
    box = rng.uniform([-0.02, -0.015, 0.0], [0.02, 0.015, 0.03], size=(2000, 3)) + [0.5, 0.0, 0.0]
    T = np.eye(4)
    T[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    T[:3, 3] = [0.5, 0.0, 0.02]
    c = contacts_from_grasp(T, box)
    assert c[0, 1] == pytest.approx(-0.015, abs=2e-3) and c[1, 1] == pytest.approx(0.015, abs=2e-3)
    with pytest.raises(InvalidInputError):
        contacts_from_grasp(T, box + [1.0, 0, 0])


@pytest.mark.parametrize(
    "cloud", [np.zeros((0, 3)), np.full((500, 3), np.nan), np.random.default_rng(0).normal(size=(10, 3))]
)
def test_bad_clouds_are_typed_errors(cloud):
    with pytest.raises(EmptyCloudError):
        prepare_cloud(cloud, np.random.default_rng(0))
    with pytest.raises(InvalidInputError):
        prepare_cloud(np.zeros((5, 2)), np.random.default_rng(0))


def test_prepare_cloud_removes_outliers_and_returns_n_points():
    rng = np.random.default_rng(0)
    pts = np.vstack([rng.normal(0, 0.02, (3000, 3)), rng.normal(0, 0.02, (20, 3)) + 0.5])
    prep = prepare_cloud(pts, rng)
    assert prep.points_m.shape == (1024, 3)
    assert np.all(np.linalg.norm(prep.points_m, axis=1) < 0.2)


def test_a_cloud_smaller_than_n_points_is_filled_with_repeats_or_kept_once():
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 0.02, (300, 3))
    prep = prepare_cloud(pts, rng, PreprocessConfig(fill_with_repeats=False))
    assert prep.n_visible == len(prep.points_m) <= 300
    assert len(np.unique(prep.source_index)) == len(prep.source_index)
    np.testing.assert_array_equal(prep.points_m, pts[prep.source_index])
    filled = prepare_cloud(pts, rng)
    assert filled.points_m.shape == (1024, 3)
    assert set(filled.source_index) == set(prep.source_index)  # the same cleaned points, some repeated


def test_reconstruction_across_a_thin_part_takes_the_closing_axis_from_the_rigid_estimate(rng):
    # A board seen 8 mm thick: contacts 8 mm apart, each transferred with a few mm of error, would turn
    # the closing axis arbitrarily; below min_separation_m the source axis is rotated by R_world_rel.
    T_s = np.eye(4)
    T_s[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    T_s[:3, 3] = [0.5, 0.0, 0.05]
    contacts = np.array([[0.5, -0.004, 0.045], [0.5, 0.004, 0.045]])
    src = make_source_grasp(T_s, contacts)
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    noisy = contacts @ R.T + rng.normal(scale=0.004, size=(2, 3))
    T_t = reconstruct_grasp(src, noisy, R_world_rel=R, min_separation_m=0.02)
    assert T_t[:3, 1] @ (R @ T_s[:3, 1]) > 1 - 1e-9
    np.testing.assert_allclose(T_t[:3, :3].T @ T_t[:3, :3], np.eye(3), atol=1e-9)
    wide = np.array([[0.5, -0.03, 0.045], [0.5, 0.03, 0.045]])  # well separated: the contacts decide
    T_w = reconstruct_grasp(make_source_grasp(T_s, wide), wide @ R.T, R_world_rel=np.eye(3), min_separation_m=0.02)
    np.testing.assert_allclose(T_w[:3, :3], R @ T_s[:3, :3], atol=1e-9)


@pytest.mark.parametrize("m", [8, 20, 31, 32, 100])
def test_farthest_point_sampling_works_on_small_clouds(m):
    from dualmanip.geometric.template import farthest_point_indices

    pts = np.random.default_rng(m).normal(size=(m, 3))
    idx = farthest_point_indices(pts, 8)
    assert len(set(idx.tolist())) == 8 and idx.max() < m


@pytest.mark.parametrize("transfer", ["rigid", "part-rigid", "deform", "canonical"])
def test_a_network_that_outputs_nan_never_gives_a_grasp(transfer):
    """Every gate compares numbers, and a comparison with NaN is False: a non-finite correspondence must be
    refused explicitly, whatever the read-out."""
    from dualmanip.geometric.checkpoint import CHECKPOINT_DIR, load_checkpoint
    from dualmanip.geometric.tracker import GeometricPath, TrackerConfig
    from dualmanip.geometric.transfer import contacts_from_grasp
    from dualmanip.geometry import make_T, transform_points

    ck = load_checkpoint(CHECKPOINT_DIR / "block_fish.pt")
    cloud = transform_points(make_T(np.eye(3), np.array([0.5, 0.0, 0.02])), ck.template.points_m)
    T_grasp = make_T(np.diag([1.0, -1.0, -1.0]), cloud.mean(axis=0))
    if transfer == "canonical":
        from dualmanip.geometric.evaluation.references import CanonicalReadOut

        path = GeometricPath(ck, seed=0, readout=CanonicalReadOut(ck.template))
    else:
        path = GeometricPath(ck, TrackerConfig(readout=ReadOutConfig(name=transfer)), seed=0)  # type: ignore[arg-type]
    path.set_grasp(cloud, T_grasp, contacts_from_grasp(T_grasp, cloud))
    with torch.no_grad():  # this checkpoint object only (the loader returns a new one each call)
        next(path.engine.net.parameters()).fill_(float("nan"))
    res = path.update(cloud)
    assert not res.ok and res.confidence == 0.0 and res.T_world_grasp is None and "finite" in res.reason


def test_a_tracker_that_keeps_a_small_cloud_as_it_is_transfers_on_it():
    """`fill_with_repeats=False`: a view with fewer points than the network's count runs as it is (the encoder's
    neighbourhoods scale with the count) and still recovers the grasp of an unmoved object."""
    from dualmanip.geometric.checkpoint import CHECKPOINT_DIR, load_checkpoint
    from dualmanip.geometric.tracker import GeometricPath, TrackerConfig
    from dualmanip.geometric.transfer import contacts_from_grasp
    from dualmanip.geometry import make_T, transform_points

    ck = load_checkpoint(CHECKPOINT_DIR / "block_fish.pt")
    pts = ck.template.points_m[np.random.default_rng(0).choice(len(ck.template.points_m), 400, replace=False)]
    cloud = transform_points(make_T(np.eye(3), np.array([0.5, 0.0, 0.02])), pts)
    T_grasp = make_T(np.diag([1.0, -1.0, -1.0]), cloud.mean(axis=0))
    cfg = TrackerConfig(correspondence=CorrespondenceConfig(preprocess=PreprocessConfig(fill_with_repeats=False)))
    path = GeometricPath(ck, cfg, seed=0)
    corr = path.set_grasp(cloud, T_grasp, contacts_from_grasp(T_grasp, cloud))
    n = len(corr.points_m)  # the 400, less what outlier removal drops
    assert 380 <= n <= 400 and len(np.unique(corr.points_m, axis=0)) == n and corr.row_mass.shape == (n,)
    res = path.update(cloud)
    assert res.ok, res.reason
    assert np.linalg.norm(res.T_world_grasp[:3, 3] - T_grasp[:3, 3]) < 0.005


@pytest.mark.parametrize("margin", [0.003, None])
def test_a_heading_search_that_cannot_beat_the_warm_start_is_not_repeated_every_frame(margin):
    """The warm start's residual sits just over `reinit_residual_m` (15 mm) and a search cannot beat it (a bent
    object that no rigid heading explains better): with a 3 mm retry margin the search runs once, and again only
    when the residual has grown by the margin or after it was well under the threshold; without one, on every
    frame over the threshold."""
    from dataclasses import replace as dc_replace

    from dualmanip.geometric.checkpoint import CHECKPOINT_DIR, load_checkpoint
    from dualmanip.geometric.tracker import GeometricPath, TrackerConfig
    from dualmanip.geometry import make_T, transform_points

    ck = load_checkpoint(CHECKPOINT_DIR / "block_fish.pt")
    cloud = transform_points(make_T(np.eye(3), np.array([0.5, 0.0, 0.02])), ck.template.points_m)
    path = GeometricPath(ck, TrackerConfig(correspondence=CorrespondenceConfig(search_retry_margin_m=margin)), seed=0)
    engine = path.engine
    real_run = engine._run
    residual_m = [0.01]
    searches = []

    real_search = engine._search

    def run(obs, T):  # every start, warm or searched, ends at this frame's residual
        out, timing = real_run(obs, T)
        return [dc_replace(c, residual_m=residual_m[0]) for c in out], timing

    def search(obs):
        searches.append(1)
        return real_search(obs)

    engine._run = run  # type: ignore[method-assign]
    engine._search = search  # type: ignore[method-assign]
    engine.T_world_norm = path.engine.correspond(cloud)[0].T_world_norm  # the first frame (a search: no warm start)
    searched = []
    for r_mm in (16.0, 16.0, 17.0, 18.5, 19.5, 11.0, 16.0):
        residual_m[0], before = 1e-3 * r_mm, len(searches)
        path.engine.correspond(cloud)
        searched.append(len(searches) > before)
    if margin is None:
        assert searched == [True, True, True, True, True, False, True]
    else:  # 16 fails; 16-18.5 are within 3 mm of it; 19.5 is not; 11 is well under 15 and clears the memory
        assert searched == [True, False, False, False, True, False, True]


def test_a_heading_search_in_chunks_finds_the_candidates_of_one_batch():
    """`search_batch` only splits the hypotheses into network passes: the candidates are those of one batch."""
    from dualmanip.geometric.checkpoint import CHECKPOINT_DIR, load_checkpoint
    from dualmanip.geometric.tracker import GeometricPath, TrackerConfig
    from dualmanip.geometry import make_T, transform_points

    ck = load_checkpoint(CHECKPOINT_DIR / "block_fish.pt")
    yaw = 0.7
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
    cloud = transform_points(make_T(R, np.array([0.5, 0.1, 0.02])), ck.template.points_m)
    found = {}
    for batch in (None, 1, 3):
        path = GeometricPath(ck, TrackerConfig(correspondence=CorrespondenceConfig(search_batch=batch)), seed=0)
        cands, _ = path.engine._search(path.engine._prepare(cloud, None))
        found[batch] = np.array([[c.residual_m, *c.T_world_norm.ravel()] for c in cands])
    assert len(found[None]) == CorrespondenceConfig().yaw_hypotheses
    for batch in (1, 3):
        np.testing.assert_allclose(found[batch], found[None], atol=1e-5)


@pytest.mark.parametrize("start", ["tracked", "network"])
def test_the_refinement_starts_from_the_last_refined_pose_carried_by_the_networks_motion(start):
    """`refine_start="tracked"`: each frame's refinement starts at the last frame's refined pose moved by the network's
    motion since then, and a heading search restarts it at the network's pose; "network": always the network's."""
    from dualmanip.geometric.checkpoint import CHECKPOINT_DIR, load_checkpoint
    from dualmanip.geometric.tracker import GeometricPath, TrackerConfig
    from dualmanip.geometry import make_T, transform_points

    ck = load_checkpoint(CHECKPOINT_DIR / "block_fish.pt")
    cloud = transform_points(make_T(np.eye(3), np.array([0.5, 0.0, 0.02])), ck.template.points_m)
    T_grasp = make_T(np.diag([1.0, -1.0, -1.0]), cloud.mean(axis=0))
    cfg = TrackerConfig(readout=ReadOutConfig(name="rigid", rigid=RigidConfig(refine_start=start)))  # type: ignore[arg-type]
    path = GeometricPath(ck, cfg, seed=0)
    refiner = path.readout.refiner  # type: ignore[attr-defined]
    assert refiner is not None
    starts: list[np.ndarray] = []
    fits: list[np.ndarray] = []  # each refinement's result
    real_fit = refiner.fit

    def fit(T_world_norm, cloud_world_m):
        starts.append(np.array(T_world_norm))
        out = real_fit(T_world_norm, cloud_world_m)
        fits.append(out.T_world_norm)
        return out

    refiner.fit = fit  # type: ignore[method-assign]
    path.set_grasp(cloud, T_grasp, contacts_from_grasp(T_grasp, cloud))
    assert path.engine.T_world_norm is not None
    T_net_last = path.engine.T_world_norm  # the network's pose at the grasp
    for k in range(3):
        T_fit_last = fits[-1]
        moved = transform_points(make_T(np.eye(3), np.array([0.004 * (k + 1), 0.002, 0.0])), cloud)
        assert path.update(moved).ok
        assert path.last is not None
        T_net = path.last.T_world_norm
        expected = T_net @ np.linalg.inv(T_net_last) @ T_fit_last if start == "tracked" else T_net
        np.testing.assert_allclose(starts[-1], expected, atol=1e-9)
        if start == "tracked":
            assert not np.allclose(starts[-1], T_net, atol=1e-6)
        T_net_last = T_net
    path.engine.T_world_norm = None  # no warm start: the next frame searches headings
    res = path.update(cloud)
    assert "reinitialised" in res.timings_ms
    np.testing.assert_allclose(starts[-1], path.last.T_world_norm, atol=1e-9)


def test_corr_eval_scores_a_picked_observed_point_denoised_and_any_other_prediction_as_predicted():
    """corr-eval's scoring rule: a prediction that is an observed (noisy) point is scored at that pixel's
    noise-free position; a prediction off the cloud — here 5 mm, and 12 mm, from the nearest observed point, as
    for a correctly placed contact on an unseen face near a seen edge — is scored where it was predicted."""
    from dualmanip.geometric.evaluation.evaluate import _scored
    from dualmanip.geometric.evaluation.sequences import Frame

    rng = np.random.default_rng(0)
    clean = rng.uniform(-0.05, 0.05, (500, 3)) * np.array([1.0, 1.0, 0.0])  # a flat patch, z = 0
    noisy = clean + rng.normal(0.0, 0.002, clean.shape)
    frame = Frame(noisy, clean, np.zeros_like(noisy))
    pred = np.array([noisy[7], [0.0, 0.0, noisy[:, 2].max() + 0.005], [noisy[:, 0].max() + 0.012, 0.0, 0.0]])
    scored = _scored(frame, pred)
    np.testing.assert_array_equal(scored[0], clean[7])
    np.testing.assert_array_equal(scored[1:], pred[1:])


def test_corr_eval_reports_the_share_of_frames_passed_on_and_their_wrong_contacts():
    from dualmanip.geometric.evaluation.evaluate import _routed

    # frames 1 and 3 passed on (their four contacts given), frame 2 refused; frames 2 and 3 had a contact > 2 cm
    r = _routed([True, False, True], [0.001, 0.004, 0.002, 0.025], [0.004, 0.05, 0.025])
    assert r["passed_pct"] == 66.7
    assert r["passed_over_2cm_pct"] == 25.0
    assert r["passed"]["n_contacts"] == 4
    assert r["wrong_frames"] == 2 and r["wrong_refused_pct"] == 50.0  # the check caught one of the two
    assert _routed([False], [], [0.001])["passed_over_2cm_pct"] == 0.0  # nothing passed: nothing wrong passed


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000))
def test_reconstruction_keeps_the_source_grasp_when_its_contacts_do_not_lie_on_its_closing_axis(seed):
    # Contacts read off a cloud seen from above: across a tube the far pad's point sits higher than the near one's.
    rng = np.random.default_rng(seed)
    T_s = np.eye(4)
    T_s[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    T_s[:3, 3] = [0.5, 0.0, 0.03]
    contacts = np.array([[0.5, -0.012, 0.016], [0.5, 0.012, 0.023]]) + rng.normal(scale=0.002, size=(2, 3))
    src = make_source_grasp(T_s, contacts)
    np.testing.assert_allclose(reconstruct_grasp(src, contacts), T_s, atol=1e-9)  # nothing moved: the same grasp
    R = Rotation.random(random_state=seed).as_matrix()
    moved = contacts @ R.T + rng.normal(scale=0.01, size=3)
    T_t = reconstruct_grasp(src, moved)
    np.testing.assert_allclose(T_t[:3, :3].T @ T_t[:3, :3], np.eye(3), atol=1e-9)
    u_s = (contacts[1] - contacts[0]) / np.linalg.norm(contacts[1] - contacts[0])
    u_t = (moved[1] - moved[0]) / np.linalg.norm(moved[1] - moved[0])
    assert abs(T_t[:3, 1] @ u_t) == pytest.approx(abs(T_s[:3, 1] @ u_s), abs=1e-9)  # its angle to the line is kept
