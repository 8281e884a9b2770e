"""Information Interaction Module: gripper model, grasp sampling, feasibility checking and the safety gate."""

import dataclasses

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from conftest import down_grasp
from dualmanip.errors import ConfigError, InvalidInputError, UnknownNameError
from dualmanip.interaction.feasibility import (
    CHECKS,
    FeasibilityChecker,
    FeasibilityConfig,
    FeasibilityVerdict,
    grasp_key,
    symmetric_twin,
)
from dualmanip.interaction.gate import ApprovedGrasp, GraspGate
from dualmanip.interaction.grasp_sampler import (
    ANYGRASP_DIR_ENV,
    AntipodalConfig,
    AntipodalSampler,
    AnyGraspSampler,
    GraspCandidate,
    get_grasp_sampler,
    lever_m,
)
from dualmanip.interaction.gripper_model import gripper_boxes, points_in_gripper
from dualmanip.robot import mjcf as robot_mjcf
from dualmanip.robot.kinematics import ArmKinematics, IKConfig
from dualmanip.robot.pick import offset_along_approach
from dualmanip.robot.spec import ROBOTIQ_2F140
from dualmanip.sim.simulation import Simulation

# -- point-cloud scenes --------------------------------------------------------------------------------------


def box_points(centre, half, spacing=0.004, R=None):
    """Points on the surface of a box (half extents ``half``), rotated by ``R`` about its centre."""
    half = np.asarray(half, float)
    faces = []
    for ax in range(3):
        a, b = [i for i in range(3) if i != ax]
        u = np.linspace(-half[a], half[a], max(2, int(round(2 * half[a] / spacing)) + 1))
        v = np.linspace(-half[b], half[b], max(2, int(round(2 * half[b] / spacing)) + 1))
        U, V = np.meshgrid(u, v)
        for sign in (-1.0, 1.0):
            P = np.zeros((U.size, 3))
            P[:, a], P[:, b], P[:, ax] = U.ravel(), V.ravel(), sign * half[ax]
            faces.append(P)
    P = np.unique(np.round(np.concatenate(faces), 7), axis=0)
    if R is not None:
        P = P @ np.asarray(R).T
    return P + np.asarray(centre, float)


def table_points(cx, cy, half=0.25, spacing=0.01, z=0.0):
    a = np.arange(-half, half + 1e-9, spacing)
    A, B = np.meshgrid(a + cx, a + cy)
    return np.stack([A.ravel(), B.ravel(), np.full(A.size, z)], axis=1)


def sphere_points(centre, radius, n, rng):
    d = rng.normal(size=(n, 3))
    return np.asarray(centre) + radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def cylinder_points(centre, radius, length, spacing=0.004):
    """A cylinder lying along world x (caps included)."""
    n_around = int(2 * np.pi * radius / spacing)
    th = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    xs = np.arange(-length / 2, length / 2 + 1e-9, spacing)
    X, TH = np.meshgrid(xs, th)
    side = np.stack([X.ravel(), radius * np.cos(TH.ravel()), radius * np.sin(TH.ravel())], axis=1)
    caps = []
    for r in np.arange(spacing, radius, spacing):
        t = np.linspace(0, 2 * np.pi, max(6, int(2 * np.pi * r / spacing)), endpoint=False)
        for x in (-length / 2, length / 2):
            caps.append(np.stack([np.full(t.size, x), r * np.cos(t), r * np.sin(t)], axis=1))
    return np.concatenate([side, *caps]) + np.asarray(centre)


def capsule_chain(start, n_links=8, radius=0.012, link_m=0.03, spacing=0.004):
    """A snake: capsules along world x lying on the table; returns points and each point's link index."""
    pts, link = [], []
    for i in range(n_links):
        c = np.asarray(start, float) + [i * link_m, 0.0, 0.0]
        body = cylinder_points(c, radius, link_m, spacing)
        body = body[np.abs(body[:, 0] - c[0]) < link_m / 2 - 1e-9]  # drop the caps: links join
        pts.append(body)
        link.append(np.full(len(body), i))
    return np.concatenate(pts), np.concatenate(link)


def tilted(T, angle_rad, axis=(1.0, 0.0, 0.0)):
    out = T.copy()
    out[:3, :3] = Rotation.from_rotvec(np.asarray(axis) * angle_rad).as_matrix() @ T[:3, :3]
    return out


# -- fixtures --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(Simulation().model)


@pytest.fixture(scope="module")
def cheap_kin() -> ArmKinematics:
    """The same arm with a short IK budget, for loops over thousands of grasps."""
    ik = IKConfig(max_restarts=0, max_iterations=30, position_tol_m=1e-3, rotation_tol_rad=np.deg2rad(0.5))
    return ArmKinematics(Simulation().model, ik)


@pytest.fixture(scope="module")
def checker(kin) -> FeasibilityChecker:
    return FeasibilityChecker(kin)


BOX_C = np.array([0.6, 0.1, 0.015])


@pytest.fixture(scope="module")
def box_scene():
    obj = box_points(BOX_C, [0.015] * 3, spacing=0.003)
    return table_points(0.6, 0.1), obj, np.ones(len(obj), dtype=bool)


# -- the gripper model mirrors the MJCF ----------------------------------------------------------------------


@pytest.mark.parametrize("opening", [0.0, 0.05, 0.14])
def test_gripper_boxes_match_the_simulated_gripper(opening):
    sim = Simulation()
    m, d = sim.model, sim.data
    for j in robot_mjcf.FINGER_JOINTS:
        d.qpos[m.jnt_qposadr[sim.id("joint", j)]] = opening / 2
    mujoco.mj_kinematics(m, d)
    site = sim.id("site", robot_mjcf.TCP_SITE)
    R, p = d.site_xmat[site].reshape(3, 3), d.site_xpos[site]
    boxes = gripper_boxes(opening)

    def geom_box(name):
        g = sim.id("geom", name)
        centre = R.T @ (d.geom_xpos[g] - p)
        half = np.abs(R.T @ d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g]
        return centre - half, centre + half

    for part, geom in [("pad_left", "pad_left"), ("pad_right", "pad_right")] + [
        (f"finger_{s}", f"finger_{s}_link") for s in ("left", "right")
    ]:
        lo, hi = geom_box(geom)
        np.testing.assert_allclose(boxes[part].lo, lo, atol=1e-9)
        np.testing.assert_allclose(boxes[part].hi, hi, atol=1e-9)
    # The housing box encloses the housing and the coupling cylinder (radius in x and y, its half height in z).
    lo, hi = geom_box("gripper_housing")
    g = sim.id("geom", "gripper_coupling")
    c = R.T @ (d.geom_xpos[g] - p)
    r, hz = m.geom_size[g][:2]
    for lo_, hi_ in [(lo, hi), (c - [r, r, hz], c + [r, r, hz])]:
        assert np.all(boxes["housing"].lo <= lo_ + 1e-9) and np.all(boxes["housing"].hi >= hi_ - 1e-9)
    # The pads' inner faces are the opening apart.
    assert boxes["pad_left"].lo[1] - boxes["pad_right"].hi[1] == pytest.approx(opening)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 0.14))
def test_points_in_gripper_is_frame_invariant_and_twin_symmetric(seed, opening):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.uniform(-1, 1, 3)
    local = rng.uniform([-0.05, -0.1, -0.22], [0.05, 0.1, 0.03], size=(400, 3))
    world = local @ T[:3, :3].T + T[:3, 3]
    masks = points_in_gripper(T, opening, world)
    for name, box in gripper_boxes(opening).items():
        np.testing.assert_array_equal(masks[name], box.contains(local))
    twin = points_in_gripper(symmetric_twin(T), opening, world)
    for a, b in [("pad_left", "pad_right"), ("finger_left", "finger_right"), ("housing", "housing")]:
        np.testing.assert_array_equal(masks[a], twin[b])


# -- Fig. 3: feasible, collision-prone and unintended grasps -------------------------------------------------


def test_clean_top_down_grasp_of_a_box_on_the_table_is_feasible(checker, box_scene, rng):
    scene, obj, mask = box_scene
    v = checker.check(down_grasp(*BOX_C[:2], 0.022), 0.06, scene_points=scene, object_points=obj, region_mask=mask)
    assert v.feasible, v.reasons
    assert tuple(v.checks) == CHECKS and all(v.checks.values()) and v.reasons == ()
    np.testing.assert_allclose(checker.kin.fk(v.q_grasp_rad)[:3, 3], v.T_world_grasp[:3, 3], atol=2e-3)
    T_pre = offset_along_approach(v.T_world_grasp, 0.12)
    np.testing.assert_allclose(checker.kin.fk(v.q_pregrasp_rad)[:3, 3], T_pre[:3, 3], atol=2e-3)
    # A full scene cloud that includes the object itself: its points are recognised, not collisions.
    full = np.concatenate([scene, obj + rng.normal(0, 5e-4, obj.shape)])
    v = checker.check(v.T_world_grasp, 0.06, scene_points=full, object_points=obj, region_mask=mask)
    assert v.feasible, v.reasons


def test_collision_prone_grasp_is_rejected(checker, box_scene):
    scene, obj, mask = box_scene
    T = down_grasp(*BOX_C[:2], 0.022)
    # A wall of points where the open left finger sweeps down (pad inner face at y = 0.13 for 6 cm).
    wall = box_points([0.6, 0.1 + 0.04, 0.06], [0.03, 0.002, 0.06], spacing=0.004)
    v = checker.check(T, 0.06, scene_points=np.concatenate([scene, wall]), object_points=obj, region_mask=mask)
    assert not v.feasible and not v.checks["approach_collision"]
    assert v.reasons[0].startswith("collision during approach with the scene") and "s=" in v.reasons[0]
    assert v.q_grasp_rad is None
    # A thin rod between the pad and the box is not hit on the way down, but squeezed when closing.
    rod = np.stack([np.full(15, 0.6), np.full(15, 0.1 + 0.023), np.linspace(0.0, 0.06, 15)], axis=1)
    v = checker.check(T, 0.06, scene_points=np.concatenate([scene, rod]), object_points=obj, region_mask=mask)
    assert not v.feasible and v.checks["approach_collision"] and not v.checks["closing_collision"]
    assert v.reasons[0].startswith("collision while closing")


def test_grasp_too_narrow_or_too_low_is_rejected(checker, box_scene):
    scene, obj, mask = box_scene
    T = down_grasp(*BOX_C[:2], 0.022)
    v = checker.check(T, 0.02, scene_points=scene, object_points=obj, region_mask=mask)  # pads land on the box
    assert "collision during approach with the target object" in v.reasons[0]
    v = checker.check(down_grasp(*BOX_C[:2], 0.01), 0.06, scene_points=scene, object_points=obj, region_mask=mask)
    assert v.reasons[0].startswith("below the table")
    v = checker.check(down_grasp(0.6, 0.3, 0.022), 0.06, scene_points=scene, object_points=obj, region_mask=mask)
    assert v.reasons[0].startswith("nothing between the pads")
    v = checker.check(T, 0.06, scene_points=scene, object_points=obj, region_mask=mask, confidence=0.3)
    assert v.reasons == ("low correspondence confidence 0.30 < 0.50",)
    far = down_grasp(1.6, 0.1, 0.022)
    v = checker.check(far, 0.06, scene_points=scene, object_points=obj + [1.0, 0, 0], region_mask=mask)
    assert v.reasons[0].startswith("unreachable")


def test_unintended_grasp_on_the_snakes_head_is_rejected(checker):
    snake, link = capsule_chain([0.5, 0.0, 0.012])
    region = (link == 3) | (link == 4)  # the grounded region: the snake's middle
    scene = table_points(0.6, 0.0)
    middle = down_grasp(0.5 + 3.5 * 0.03, 0.0, 0.022)
    v = checker.check(middle, 0.06, scene_points=scene, object_points=snake, region_mask=region)
    assert v.feasible, v.reasons
    head = down_grasp(0.5, 0.0, 0.022)
    v = checker.check(head, 0.06, scene_points=scene, object_points=snake, region_mask=region)
    assert not v.feasible and not v.checks["intended_contacts"]
    assert v.reasons[0].startswith("unintended grasp: the pads would close on points outside the intended region")
    # The head curled up beside the middle: one pad would close on the head.
    head_pts = sphere_points([middle[0, 3], 0.03, 0.02], 0.02, 600, np.random.default_rng(0))
    curled = np.concatenate([snake, head_pts])
    v = checker.check(
        middle, 0.12, scene_points=scene, object_points=curled, region_mask=np.r_[region, np.zeros(600, bool)]
    )
    assert v.checks.get("intended_contacts") is False, v.reasons


def test_reachability_tries_the_180_degree_twin(checker, box_scene):
    scene, obj, mask = box_scene
    T = down_grasp(*BOX_C[:2], 0.022, yaw_rad=np.pi)  # the twin nearer the home wrist is yaw 0
    v = checker.check(T, 0.06, scene_points=scene, object_points=obj, region_mask=mask)
    assert v.feasible
    R_home = checker.kin.fk(checker.kin.q_rest)[:3, :3]
    nearer = max((T, symmetric_twin(T)), key=lambda X: np.trace(R_home.T @ X[:3, :3]))
    np.testing.assert_array_equal(v.T_world_grasp, nearer)
    gate = GraspGate(checker)
    for pose in (T, v.T_world_grasp):  # either the request or the twin the checker used
        approved = gate.approve(pose, 0.06, v, time_s=1.0)
        assert approved is not None and np.allclose(approved.T_world_grasp, v.T_world_grasp)


# -- the gate ----------------------------------------------------------------------------------------------------


def test_gate_binds_verdicts_to_their_grasp_and_checker(checker, kin, box_scene):
    scene, obj, mask = box_scene
    T = down_grasp(*BOX_C[:2], 0.022)
    v = checker.check(T, 0.06, scene_points=scene, object_points=obj, region_mask=mask)
    gate = GraspGate(checker)
    ok = gate.approve(T, 0.06, v, 2.0)
    assert isinstance(ok, ApprovedGrasp) and ok.issued_at_s == 2.0 and ok.verdict is v
    with pytest.raises(ValueError):
        ok.T_world_grasp[0, 3] = 1.0  # read-only
    moved = T.copy()
    moved[0, 3] += 0.001
    forged = dataclasses.replace(v, request_key=grasp_key(moved, 0.06))
    other_checker_v = FeasibilityChecker(kin).check(T, 0.06, scene_points=scene, object_points=obj, region_mask=mask)
    rejected = [
        gate.approve(moved, 0.06, v, 3.0),  # another pose
        gate.approve(T, 0.07, v, 3.0),  # another opening
        gate.approve(moved, 0.06, forged, 3.0),  # edited verdict
        gate.approve(T, 0.06, other_checker_v, 3.0),  # not this gate's checker
        gate.approve(T, 0.06, "feasible", 3.0),  # type: ignore[arg-type]
        gate.approve(np.full((4, 4), np.nan), 0.06, v, 3.0),
    ]
    assert rejected == [None] * 6
    log = gate.log
    assert [r.approved for r in log] == [True] + [False] * 6
    assert "another grasp" in log[1].reasons[0] and "not issued" in log[3].reasons[0]
    with pytest.raises(TypeError, match="only by GraspGate"):
        ApprovedGrasp(T, 0.06, v, 0.0)


def _random_scene(rng):
    """A table (usually), 0-3 clutter primitives and a target object on the table; region mask variants."""
    cx, cy = rng.uniform(0.4, 0.75), rng.uniform(-0.3, 0.3)
    parts = [table_points(cx, cy, half=0.2, spacing=0.015)] if rng.random() < 0.9 else []
    for _ in range(rng.integers(0, 4)):
        c = [cx + rng.uniform(-0.15, 0.15), cy + rng.uniform(-0.15, 0.15), rng.uniform(0.0, 0.15)]
        kind = rng.integers(3)
        if kind == 0:
            parts.append(
                box_points(c, rng.uniform(0.005, 0.04, 3), 0.008, Rotation.random(random_state=rng).as_matrix())
            )
        elif kind == 1:
            parts.append(sphere_points(c, rng.uniform(0.01, 0.05), 150, rng))
        else:
            parts.append(box_points(c, [rng.uniform(0.02, 0.1), rng.uniform(0.02, 0.1), 0.0005], 0.01))  # a plane
    half = np.array([rng.uniform(0.008, 0.06), rng.uniform(0.008, 0.06), rng.uniform(0.01, 0.05)])
    centre = np.array([cx, cy, half[2]])
    yaw = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
    obj = box_points(centre, half, 0.006, yaw) if rng.random() < 0.7 else sphere_points(centre, half[2], 300, rng)
    obj = obj[obj[:, 2] >= -1e-9]
    r = rng.random()
    if r < 0.5:
        mask = np.ones(len(obj), bool)
    elif r < 0.8:
        mask = (obj - centre) @ rng.normal(size=3) > 0  # a half of the object
    else:
        mask = rng.random(len(obj)) < rng.random()
    scene = np.concatenate(parts) if parts else sphere_points([cx + 0.3, cy, 0.1], 0.02, 50, rng)
    return scene, obj, mask, centre, half


def _random_grasp(rng, centre, half, sampler_pick):
    r = rng.random()
    if r < 0.15 and sampler_pick is not None:
        return sampler_pick.T_world_grasp.copy(), sampler_pick.opening_m
    if r < 0.75:  # aimed at the object, more or less top-down
        T = down_grasp(
            centre[0] + rng.normal(0, 0.01), centre[1] + rng.normal(0, 0.01),
            rng.uniform(0.0, 2 * half[2] + 0.03), rng.uniform(-np.pi, np.pi),
        )  # fmt: skip
        axis = rng.normal(size=3)
        return tilted(T, rng.normal(0, 0.3), axis / np.linalg.norm(axis)), float(rng.uniform(0.0, 0.16))
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform([-0.2, -0.8, -0.1], [1.3, 0.8, 0.8])
    return T, float(rng.uniform(-0.01, 0.16))


def _independent_recheck(checker, approved, inputs):
    """Re-derive an approved grasp's safety without the checker's swept-volume code: the verdict is
    feasible and signed, IK reproduces the pose, discrete poses along the approach hold (almost) no points,
    and a fresh check on the verdict's own inputs agrees."""
    scene, obj, mask, conf = inputs
    v = approved.verdict
    assert v.feasible and checker.verify(v) and all(v.checks[c] for c in CHECKS) and not v.reasons
    T, o = approved.T_world_grasp, approved.opening_m
    assert np.linalg.norm(checker.kin.fk(v.q_grasp_rad)[:3, 3] - T[:3, 3]) < 2e-3
    pts = np.concatenate([scene, obj])
    for s in np.linspace(0.0, 1.0, 7):
        masks = points_in_gripper(offset_along_approach(T, (1 - s) * 0.12), o, pts)
        assert sum(int(m.sum()) for m in masks.values()) <= 3
    again = checker.check(T, o, scene_points=scene, object_points=obj, region_mask=mask, confidence=conf)
    assert again.feasible, again.reasons


def _gate_property(kin, n_requests, seed):
    """Random scenes, grasps and verdict inputs through the gate; every approval is re-checked."""
    checker = FeasibilityChecker(kin)
    sampler = AntipodalSampler(AntipodalConfig(max_region_points=80, pairs_per_candidate=2, tilts_per_pair=1))
    gate = GraspGate(checker)
    rng = np.random.default_rng(seed)
    verdicts, inputs, requests = [], {}, []
    for i in range(n_requests):
        if i % 25 == 0:
            scene, obj, mask, centre, half = _random_scene(rng)
            pick = None
            if i % 100 == 0 and mask.sum() >= 2:
                cands = sampler.sample(obj, mask, rng=rng, n_candidates=3)
                pick = cands[0] if cands else None
        T, opening = _random_grasp(rng, centre, half, pick)
        conf = float(rng.uniform(0.3, 1.0))
        try:
            v = checker.check(T, opening, scene_points=scene, object_points=obj, region_mask=mask, confidence=conf)
            verdicts.append(v)
            inputs[id(v)] = (scene, obj, mask, conf)
        except InvalidInputError:
            v = None
        kind = str(rng.choice(["honest"] * 6 + ["stale", "moved", "tampered", "twin"]))
        T_req, v_req = T, v
        if kind == "stale":
            v_req = verdicts[int(rng.integers(len(verdicts)))] if verdicts else None
        elif kind == "moved":
            T_req = T.copy()
            T_req[:3, 3] += rng.normal(0, 0.002, 3)
        elif kind == "tampered" and v is not None:
            v_req = dataclasses.replace(v, feasible=True, reasons=(), checks=dict.fromkeys(CHECKS, True))
            inputs[id(v_req)] = inputs[id(v)]
        elif kind == "twin":
            T_req = symmetric_twin(T)
        approved = gate.approve(T_req, opening, v_req, time_s=0.01 * i)
        requests.append((kind, T_req, opening, v, v_req, approved))
    log = gate.log
    assert len(log) == n_requests
    n_approved = n_infeasible = 0
    for rec, (kind, T_req, opening, v, v_req, approved) in zip(log, requests, strict=True):
        assert rec.approved == (approved is not None)
        if kind == "honest" and v is not None and not v.feasible:
            n_infeasible += 1
            assert not rec.approved and rec.reasons[0].startswith("infeasible")
        if approved is None:
            continue
        n_approved += 1
        # Only a checker-issued, feasible verdict for this very grasp (or its twin) gets through.
        assert v_req is not None and v_req.feasible
        assert kind != "tampered" or v.feasible  # "tampering" a feasible verdict into itself changes nothing
        assert grasp_key(T_req, opening) in (v_req.request_key, grasp_key(v_req.T_world_grasp, opening))
        _independent_recheck(checker, approved, inputs[id(v_req)])
    return n_approved, n_infeasible


def test_gate_never_approves_an_infeasible_grasp(cheap_kin):
    n_approved, n_infeasible = _gate_property(cheap_kin, 10_000, seed=11)
    # The scenes must exercise both outcomes, or the property says nothing.
    assert n_approved >= 50 and n_infeasible >= 1000, (n_approved, n_infeasible)


@pytest.mark.slow
def test_gate_never_approves_an_infeasible_grasp_long(kin):
    n_approved, _ = _gate_property(kin, 50_000, seed=12)
    assert n_approved >= 300


# -- the antipodal sampler ---------------------------------------------------------------------------------------


def _objects():
    box = box_points(BOX_C, [0.015] * 3, spacing=0.003)
    cyl = cylinder_points([0.55, -0.1, 0.02], 0.02, 0.12)
    snake, link = capsule_chain([0.5, 0.15, 0.012])
    return {
        "box": (box, np.ones(len(box), bool), table_points(*BOX_C[:2])),
        "cylinder": (cyl, np.abs(cyl[:, 0] - 0.55) < 0.03, table_points(0.55, -0.1)),
        "snake": (snake, (link == 3) | (link == 4), table_points(0.6, 0.15)),
    }


@pytest.mark.parametrize("name", ["box", "cylinder", "snake"])
def test_antipodal_sampler_finds_feasible_grasps_in_the_region(name, checker):
    obj, mask, scene = _objects()[name]
    sampler = get_grasp_sampler("antipodal")
    cands = sampler.sample(obj, mask, rng=np.random.default_rng(3), n_candidates=8)
    assert len(cands) >= 3
    for c in cands:
        idx = [int(np.flatnonzero(np.all(obj == p, axis=1))[0]) for p in c.contacts_world_m]
        assert mask[idx].all(), "contacts must lie inside the region mask"
        width = np.linalg.norm(c.contacts_world_m[1] - c.contacts_world_m[0])
        assert width <= 0.13 + 1e-9 and c.opening_m <= ROBOTIQ_2F140.stroke_m
        R = c.T_world_grasp[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
        y = (c.contacts_world_m[1] - c.contacts_world_m[0]) / width
        assert y @ R[:, 1] > 0.999  # closing axis through the contacts, -y contact first
    assert [c.score for c in cands] == sorted((c.score for c in cands), reverse=True)
    feasible = [
        checker.check(c.T_world_grasp, c.opening_m, scene_points=scene, object_points=obj, region_mask=mask).feasible
        for c in cands[:3]
    ]
    assert any(feasible), name
    assert cands[0].T_world_grasp[2, 2] < -0.7  # preferably from above


def test_antipodal_sampler_is_deterministic_for_a_seed():
    obj, mask, _ = _objects()["snake"]
    sampler = AntipodalSampler()
    a, b = (sampler.sample(obj, mask, rng=np.random.default_rng(5), n_candidates=6) for _ in range(2))
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.T_world_grasp, y.T_world_grasp)
        np.testing.assert_array_equal(x.contacts_world_m, y.contacts_world_m)
        assert x.score == y.score and x.opening_m == y.opening_m


# -- AnyGrasp --------------------------------------------------------------------------------------------------


def test_anygrasp_without_the_sdk_is_a_clear_config_error(monkeypatch, tmp_path):
    monkeypatch.delenv(ANYGRASP_DIR_ENV, raising=False)
    with pytest.raises(ConfigError, match=f"{ANYGRASP_DIR_ENV} is not set.*anygrasp_sdk.*antipodal"):
        get_grasp_sampler("anygrasp")
    monkeypatch.setenv(ANYGRASP_DIR_ENV, str(tmp_path))
    with pytest.raises(ConfigError, match="checkpoint"):
        get_grasp_sampler("anygrasp")
    (tmp_path / "checkpoint_detection.tar").write_bytes(b"")
    (tmp_path / "license").mkdir()
    with pytest.raises(ConfigError, match="cannot import the AnyGrasp SDK"):
        get_grasp_sampler("anygrasp")
    with pytest.raises(UnknownNameError, match="antipodal"):
        get_grasp_sampler("antipodl")


class _FakeGraspGroup:
    """The graspnetAPI GraspGroup surface AnyGraspSampler uses."""

    def __init__(self, translations, rotations, depths, scores):
        self.translations, self.rotation_matrices = np.asarray(translations), np.asarray(rotations)
        self.depths, self.scores = np.asarray(depths), np.asarray(scores)
        self.widths = np.full(len(scores), 0.05)

    def __len__(self):
        return len(self.scores)

    def nms(self):
        return self

    def sort_by_score(self):
        return self


def test_anygrasp_candidates_are_converted_and_filtered_to_the_region():
    snake, link = capsule_chain([0.5, 0.0, 0.012])
    region = (link == 3) | (link == 4)
    # graspnet frame: x = approach (down), y = closing (world y); centres at the middle and at the head.
    R_g = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], np.cross([0.0, 0.0, -1.0], [0.0, 1.0, 0.0])], axis=1)
    centres = [[0.5 + 3.5 * 0.03, 0.0, 0.02], [0.5, 0.0, 0.02]]

    class Detector:
        def get_grasp(self, points, colors, lims, **kw):
            assert points.dtype == np.float32 and colors.shape == points.shape and len(lims) == 6
            return _FakeGraspGroup(centres, [R_g, R_g], [0.02, 0.02], [0.5, 0.9]), None

    cands = AnyGraspSampler(detector=Detector()).sample(snake, region, rng=np.random.default_rng(0), n_candidates=4)
    assert len(cands) == 1  # the higher-scoring head grasp is discarded: its contacts are outside the mask
    c = cands[0]
    np.testing.assert_allclose(c.T_world_grasp[:3, 2], [0, 0, -1], atol=1e-12)  # our approach = their x
    np.testing.assert_allclose(c.T_world_grasp[:3, 1], [0, 1, 0], atol=1e-12)
    assert c.T_world_grasp[2, 3] == pytest.approx(0.02 - (0.02 - 0.019))  # fingertips where AnyGrasp's are
    assert abs(c.contacts_world_m[0, 1] + 0.012) < 2e-3 and abs(c.contacts_world_m[1, 1] - 0.012) < 2e-3


# -- malformed input -------------------------------------------------------------------------------------------


def test_empty_and_nan_clouds_are_typed_errors(checker, box_scene):
    scene, obj, mask = box_scene
    T = down_grasp(*BOX_C[:2], 0.022)
    bad_obj = obj.copy()
    bad_obj[3] = np.nan
    cases = [
        dict(scene_points=np.zeros((0, 3)), object_points=obj, region_mask=mask),
        dict(scene_points=scene, object_points=np.zeros((0, 3)), region_mask=np.zeros(0, bool)),
        dict(scene_points=scene, object_points=bad_obj, region_mask=mask),
        dict(scene_points=scene[:, :2], object_points=obj, region_mask=mask),
        dict(scene_points=scene, object_points=obj, region_mask=mask[:-1]),
        dict(scene_points=scene, object_points=obj, region_mask=mask.astype(int)),
    ]
    for kwargs in cases:
        with pytest.raises(InvalidInputError):
            checker.check(T, 0.06, **kwargs)
    with pytest.raises(InvalidInputError):
        checker.check(np.full((4, 4), np.nan), 0.06, scene_points=scene, object_points=obj, region_mask=mask)
    with pytest.raises(InvalidInputError):
        checker.check(T, 0.06, scene_points=scene, object_points=obj, region_mask=mask, confidence=float("nan"))
    sampler = AntipodalSampler()
    rng = np.random.default_rng(0)
    for pts, m in [(np.zeros((0, 3)), np.zeros(0, bool)), (bad_obj, mask), (obj, np.zeros(len(obj), bool))]:
        with pytest.raises(InvalidInputError):
            sampler.sample(pts, m, rng=rng, n_candidates=4)


def test_verdicts_are_immutable_records(checker, box_scene):
    scene, obj, mask = box_scene
    v = checker.check(down_grasp(*BOX_C[:2], 0.022), 0.06, scene_points=scene, object_points=obj, region_mask=mask)
    assert isinstance(v, FeasibilityVerdict)
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.feasible = False  # type: ignore[misc]
    with pytest.raises(TypeError):
        v.checks["reachability"] = False  # type: ignore[index]
    with pytest.raises(ValueError):
        v.q_grasp_rad[0] = 0.0
    cfg = FeasibilityConfig(fail_fast=False)
    full = FeasibilityChecker(checker.kin, cfg).check(
        down_grasp(*BOX_C[:2], 0.005), 0.02, scene_points=scene, object_points=obj, region_mask=mask, confidence=0.1
    )
    assert tuple(full.checks) == CHECKS and len(full.reasons) >= 3  # all checks ran, several failed


def test_grasps_on_a_thin_top_edge_keep_the_pads_on_the_region():
    # An upright board (1.3 mm, seen ~8 mm thick) whose grounded region is its top 9 mm: the pads must not
    # reach far below it (they would close on the rest of the face: an unintended grasp).
    from dualmanip.methods.semantic_job import extent_grasps

    r = np.random.default_rng(0)
    n = 3000
    board = np.column_stack([r.uniform(0.45, 0.58, n), r.normal(0.1, 0.002, n), r.uniform(0.02, 0.05, n)])
    region = board[:, 2] > 0.041
    fingertip = lambda T: (T[:3, 3] + ROBOTIQ_2F140.pad_length_m / 2 * T[:3, 2])[2]  # noqa: E731
    for c in AntipodalSampler().sample(board, region, rng=np.random.default_rng(1), n_candidates=8):
        assert fingertip(c.T_world_grasp) > 0.041 - 0.006
    ext = extent_grasps(board, region)
    assert ext and all(fingertip(c.T_world_grasp) > 0.041 - 0.004 for c in ext)


def test_a_low_block_seen_from_above_is_grasped_down_beside_it():
    # A 30 mm block on the table, seen from above: its top and the upper part of its long sides. Its grasp
    # region is its middle. The pads must reach down its sides (to just above the table), not stop at the
    # top face they can see (they would close on 2 mm of it and slip).
    from dualmanip.methods.semantic_job import extent_grasps

    r = np.random.default_rng(0)
    top = np.column_stack([r.uniform(0.50, 0.59, 1500), r.uniform(0.078, 0.122, 1500), np.full(1500, 0.030)])
    side = np.column_stack([r.uniform(0.50, 0.59, 600), np.repeat([0.078, 0.122], 300), r.uniform(0.022, 0.030, 600)])
    block = np.vstack([top, side]) + r.normal(0, 0.0005, (2100, 3))
    region = np.abs(block[:, 0] - 0.545) < 0.02
    fingertip = lambda T: (T[:3, 3] + ROBOTIQ_2F140.pad_length_m / 2 * T[:3, 2])[2]  # noqa: E731
    ext = extent_grasps(block, region)
    assert ext and all(fingertip(c.T_world_grasp) < 0.012 for c in ext)
    for c in AntipodalSampler().sample(block, region, rng=np.random.default_rng(1), n_candidates=8):
        assert fingertip(c.T_world_grasp) < 0.016  # tilted ones rise to keep their corners off the table


@settings(max_examples=40, deadline=None)
@given(
    yaw=st.floats(-np.pi, np.pi),
    along=st.floats(-0.1, 0.1),
    across=st.floats(-0.1, 0.1),
    up=st.floats(-0.1, 0.1),
    shift=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
)
def test_grasp_lever_is_the_horizontal_offset_across_the_closing_axis(yaw, along, across, up, shift):
    # Gravity turns a pinched part about the closing axis by the centre's horizontal offset across it:
    # moving the centre along the closing axis or straight up changes nothing, and the lever is the same
    # wherever the grasp is and whichever way it faces.
    R = Rotation.from_euler("z", yaw).as_matrix() @ np.diag([1.0, -1.0, -1.0])  # top-down: z down
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(shift)
    contacts = T[:3, 3] + np.outer([-0.02, 0.02], R[:, 1])
    c = GraspCandidate(T, contacts, 0.07, 1.0)
    centre = T[:3, 3] + along * R[:, 0] + across * R[:, 1] + up * np.array([0.0, 0.0, 1.0])
    assert lever_m(c, centre) == pytest.approx(abs(along), abs=1e-9)


class _Sampler:
    """Offers only the candidates it was given."""

    def __init__(self, cands):
        self.cands = cands

    def sample(self, object_points, region_mask, *, rng, n_candidates=16):
        return list(self.cands)


class _AcceptAll:
    """A checker that approves every grasp (initial_grasp's order is what is under test)."""

    def check(self, T_world_grasp, opening_m, **_):
        return FeasibilityVerdict(True, (), {c: True for c in CHECKS}, None, None, T_world_grasp, opening_m, "")


def test_a_pinch_far_from_the_centre_is_tried_after_the_regions_extent_grasps():
    # An upright board seen from one side: the only antipodal pair the sampler finds is at its far end
    # (a card's bracket, 70 mm from its centre). Its weight would turn it in the pads: the region's
    # extent grasp over the middle is tried first; without a lever limit the pinch at the end is.
    import types

    from dualmanip.methods.semantic_job import initial_grasp

    r = np.random.default_rng(0)
    board = np.column_stack([r.uniform(0.42, 0.58, 3000), r.normal(0.1, 0.002, 3000), r.uniform(0.02, 0.1, 3000)])
    region = board[:, 2] > 0.09
    T_end = down_grasp(0.57, 0.1, 0.095)
    end = GraspCandidate(T_end, T_end[:3, 3] + np.outer([-0.002, 0.002], T_end[:3, 1]), 0.04, 0.9)
    snap = types.SimpleNamespace(view=types.SimpleNamespace(points_m=board, in_region=region), scene_m=board)

    def first(max_lever_m):
        g, _, tried, _ = initial_grasp(
            snap, _AcceptAll(), np.zeros(7), r, sampler=_Sampler([end]), max_lever_m=max_lever_m
        )
        return g, tried

    g, tried = first(0.03)
    assert g is not end and tried == 1
    assert abs(g.T_world_grasp[0, 3] - board[:, 0].mean()) < 0.03
    assert first(None)[0] is end
