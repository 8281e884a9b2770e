"""The baselines' own parts: the 2-D point tracker, the keypoint rigid fit, the ICP pose tracker, the
tilt levelling, CLEA's embedded verifier and its verify → re-plan cycle."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dualmanip.errors import ConfigError, InvalidInputError
from dualmanip.geometry import invert_T, pca_normals, weighted_rigid_fit
from dualmanip.methods.clea import CLEA, EmbeddedVerifier, PlanCheck
from dualmanip.methods.interaction import InteractionMethod
from dualmanip.methods.levelling import level_small_tilt
from dualmanip.methods.omnimanip import PointToPlaneICP
from dualmanip.methods.point_tracker import CoTracker3Tracker, LucasKanadeTracker, get_tracker
from dualmanip.methods.registry import INTERACTION
from dualmanip.methods.rekep import fit_rigid
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.episode import run_episode
from dualmanip.runtime.method import LatencyPolicy
from dualmanip.sim.env import EnvConfig, TaskEnv

cv2 = pytest.importorskip("cv2")


def _texture(h: int = 120, w: int = 160, seed: int = 0) -> np.ndarray:
    """Smooth random RGB texture (blurred noise): trackable everywhere."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w, 3)).astype(np.float32), (0, 0), 2.0)
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return img.astype(np.uint8)


def _shift(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    M = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def test_lucas_kanade_follows_a_subpixel_translation_of_a_texture():
    img = _texture()
    pts = np.array([[40.0, 30.0], [80.0, 60.0], [120.0, 90.0], [60.5, 85.25], [100.0, 40.0]])
    tracker = LucasKanadeTracker()
    tracker.start(img, pts)
    res = tracker.track(_shift(img, 3.4, -2.1))
    assert res.ok.all()
    np.testing.assert_allclose(res.points_px, pts + [3.4, -2.1], atol=0.1)
    res = tracker.track(_shift(img, 6.8, -4.2))  # frame to frame: the second step starts from the first
    np.testing.assert_allclose(res.points_px, pts + [6.8, -4.2], atol=0.15)


def test_lucas_kanade_loses_an_occluded_point_and_tracks_it_again_after_a_reseed():
    img = _texture()
    pts = np.array([[40.0, 30.0], [80.0, 60.0]])
    tracker = LucasKanadeTracker()
    tracker.start(img, pts)
    nxt = _shift(img, 2.0, 1.0)
    nxt[50:72, 70:92] = 128  # a flat occluder over the second point: nothing to track there
    res = tracker.track(nxt)
    assert res.ok.tolist() == [True, False]
    np.testing.assert_allclose(res.points_px[1], pts[1])  # a lost point keeps its last position
    assert not tracker.track(nxt).ok[1]  # and stays lost
    tracker.reseed(np.array([1]), np.array([[30.0, 90.0]]))
    res = tracker.track(_shift(nxt, 1.0, 0.0))
    assert res.ok.all()
    np.testing.assert_allclose(res.points_px[1], [31.0, 90.0], atol=0.15)
    tracker.drop(np.array([0]))
    assert not tracker.track(nxt).ok[0]


def test_lucas_kanade_rejects_bad_input():
    tracker = LucasKanadeTracker()
    with pytest.raises(InvalidInputError, match="start"):
        tracker.track(_texture())
    with pytest.raises(InvalidInputError, match=r"\(K, 2\)"):
        tracker.start(_texture(), np.array([[np.nan, 1.0]]))
    tracker.start(_texture(), np.array([[10.0, 10.0]]))
    with pytest.raises(InvalidInputError, match="size changed"):
        tracker.track(_texture(60, 80))


def test_cotracker3_without_its_weights_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="weights not found"):
        CoTracker3Tracker(checkpoint=tmp_path / "scaled_online.pth")
    with pytest.raises(ConfigError):
        get_tracker("cotracker3", checkpoint=tmp_path / "missing.pth")
    assert get_tracker("lucas-kanade").name == "lucas-kanade"


def _random_T(rng: np.random.Generator, max_deg: float, max_m: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) / np.sqrt(3) * np.deg2rad(max_deg)).as_matrix()
    T[:3, 3] = rng.uniform(-max_m, max_m, 3)
    return T


def test_keypoint_rigid_fit_recovers_a_motion_and_drops_a_wrong_track(rng):
    ref = rng.uniform(-0.05, 0.05, (10, 3)) + [0.6, 0.2, 0.03]
    T = _random_T(rng, 30, 0.1)
    now = ref @ T[:3, :3].T + T[:3, 3]
    now[3] += [0.0, 0.04, 0.0]  # one keypoint slid onto the background
    fit, used = fit_rigid(ref, now, np.ones(10), 0.01)
    assert fit is not None
    assert used.tolist() == [i != 3 for i in range(10)]
    np.testing.assert_allclose(fit, T, atol=1e-9)
    assert fit_rigid(ref[:2], now[:2], np.ones(2), 0.01)[0] is None  # two points fix no rigid motion


def test_rotation_prior_holds_only_the_direction_the_keypoints_do_not_span(rng):
    # Keypoints on a thin line along x: the roll about x is unobservable, yaw about z is not.
    ref = np.stack([np.linspace(-0.05, 0.05, 8), rng.normal(0, 1e-4, 8), np.zeros(8)], axis=1)
    R = Rotation.from_euler("xz", [40, 20], degrees=True).as_matrix()
    now = ref @ R.T
    T = weighted_rigid_fit(ref, now, np.ones(8), R_prior=np.eye(3), prior=1e-4)
    roll, _, yaw = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
    assert abs(yaw - 20) < 1.0 and abs(roll) < 5.0


def test_point_to_plane_icp_registers_a_moved_partial_view(rng):
    # A box surface (8 x 3 x 2 cm) as the model; the observation is its top, one side and one end, moved
    # (without an end face, sliding along the box is unobservable for any point-to-plane ICP).
    u = rng.uniform(-1, 1, (6000, 3)) * [0.04, 0.015, 0.01]
    face = rng.integers(0, 3, 6000)
    u[np.arange(6000), face] = np.sign(rng.normal(size=6000)) * np.array([0.04, 0.015, 0.01])[face]
    model = u + [0.6, 0.2, 0.01]
    c = model.mean(0)
    T_true = _random_T(rng, 8, 0.01)
    T_true[:3, 3] += c - T_true[:3, :3] @ c  # turned about the box's centre, moved up to 1 cm
    seen = model[(u[:, 2] > 0.0099) | (u[:, 1] > 0.0149) | (u[:, 0] > 0.0399)][:1000]
    obs = seen @ T_true[:3, :3].T + T_true[:3, 3] + rng.normal(0, 5e-4, seen.shape)
    icp = PointToPlaneICP(model, pca_normals(model, 16))
    fit = icp.fit(obs, np.eye(4), pca_normals(obs, 16))
    T_est = invert_T(fit.T_model_obs)
    assert fit.fitness > 0.9
    np.testing.assert_allclose(T_est[:3, :3] @ c + T_est[:3, 3], T_true[:3, :3] @ c + T_true[:3, 3], atol=2e-3)
    assert np.degrees(Rotation.from_matrix(T_est[:3, :3] @ T_true[:3, :3].T).magnitude()) < 1.5


# -- CLEA's embedded verifier -------------------------------------------------------------------------------
BAR = np.random.default_rng(7).uniform(-1, 1, (400, 3)) * [0.05, 0.01, 0.005] + [0.6, 0.3, 0.02]


def _moved(points: np.ndarray, shift_m: np.ndarray, yaw_deg: float) -> np.ndarray:
    c = points.mean(0)
    R = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    return (points - c) @ R.T + c + shift_m


@settings(max_examples=60, deadline=None)
@given(
    shift_cm=st.floats(0.0, 4.0).filter(lambda s: abs(s - 2.0) > 0.05),
    heading=st.floats(0.0, 2 * np.pi),
    yaw_deg=st.floats(-30.0, 30.0).filter(lambda y: abs(abs(y) - 10.0) > 0.1),
)
def test_verifier_says_the_plan_holds_iff_the_object_moved_less_than_2_cm_and_turned_less_than_10_deg(
    shift_cm, heading, yaw_deg
):
    shift = shift_cm / 100 * np.array([np.cos(heading), np.sin(heading), 0.0])
    check = EmbeddedVerifier().verify(BAR, _moved(BAR, shift, yaw_deg))
    assert check.holds == (shift_cm < 2.0 and abs(yaw_deg) < 10.0)
    assert check.shift_m == pytest.approx(shift_cm / 100, abs=1e-9)
    assert check.turn_deg == pytest.approx(abs(yaw_deg), abs=0.05)  # the sample axis is not exactly level
    assert ("moved" in check.reason) == (shift_cm > 2.0)
    assert ("turned" in check.reason) == (abs(yaw_deg) > 10.0)


def test_verifier_ignores_the_axis_of_a_round_object_and_keeps_the_plan_when_it_cannot_see():
    ball = np.random.default_rng(3).normal(size=(500, 3))
    ball = 0.02 * ball / np.linalg.norm(ball, axis=1, keepdims=True)
    check = EmbeddedVerifier().verify(ball, _moved(ball, np.zeros(3), 45.0))
    assert check.holds and check.turn_deg is None
    hidden = EmbeddedVerifier().verify(BAR, BAR[:5] + 0.1)
    assert hidden.holds and "hardly visible" in hidden.reason


class _AlwaysBroken:
    def verify(self, planned_m, current_m):
        return PlanCheck(False, 0.05, None, "object moved 5.0 cm")


def test_clea_holds_and_replans_after_a_failed_verification_charging_both_model_calls():
    call_s = 0.4
    method = InteractionMethod(CLEA(profile="qwen", verifier=_AlwaysBroken()), INTERACTION)
    env = TaskEnv("block-placement", "static", EnvConfig(rates=Rates(camera_hz=5.0), max_episode_s=6.0))
    # The first plan is shared (charged vlm_call_s); CLEA-qwen's own calls are charged local_vlm_call_s. The
    # episode leaves room for the first plan's measured wall time (grasp sampling: seconds on a loaded machine).
    run_episode(env, method, 0, latency=LatencyPolicy(vlm_call_s=0.3, local_vlm_call_s=call_s), settle_s=0.0)
    st = method.stats
    assert st.replans >= 1 and st.geometric_updates == 0
    assert len(st.adaptation_latency_s) == st.replans
    # a verification, then a re-plan: together the paper's per-adaptation figure (half of it each)
    assert all(lat >= call_s - 1e-9 for lat in st.adaptation_latency_s)
    assert any("re-planning, arm held" in n for n in st.notes)


def test_level_small_tilt_keeps_the_turn_and_the_centre_and_drops_only_a_small_tilt():
    c = np.array([0.6, 0.2, 0.02])
    for tilt_deg, kept in ((3.0, False), (8.0, True)):
        R = Rotation.from_euler("zx", [35.0, tilt_deg], degrees=True).as_matrix()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, [0.05, -0.02, 0.0]
        out = level_small_tilt(T, c, np.deg2rad(5.0))
        np.testing.assert_allclose(out[:3, :3] @ c + out[:3, 3], R @ c + T[:3, 3], atol=1e-12)
        if kept:
            np.testing.assert_allclose(out, T)
        else:
            np.testing.assert_allclose(out[:3, 2], [0, 0, 1], atol=1e-12)  # level again
            yaw = Rotation.from_matrix(out[:3, :3]).as_euler("zyx", degrees=True)[0]
            assert yaw == pytest.approx(35.0, abs=0.2)
