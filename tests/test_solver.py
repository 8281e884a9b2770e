"""The SE(3) pose solver: recovers known poses from constraints generated from them, warm-starts, refuses
unreachable targets; and (slow) the solved release poses complete the static tasks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dualmanip.geometry import invert_T, make_T, random_rotation, rotation_angle_rad, yaw_matrix
from dualmanip.robot.kinematics import ArmKinematics, IKConfig
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.semantic.anchors import ActiveObject, build_anchors
from dualmanip.semantic.constraint_generation import EmbeddedConstraintGenerator
from dualmanip.semantic.constraints import ConstraintSet, PointPoint
from dualmanip.semantic.grounding import Grounding
from dualmanip.semantic.plan import Stage
from dualmanip.semantic.solver import solve_pose
from dualmanip.sim.simulation import Simulation


def _turn(rng: np.random.Generator, max_rad: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=3)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * rng.uniform(0, max_rad)).as_matrix()


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), yaw_deg=st.sampled_from([0.0, 90.0, 180.0, -90.0]))
def test_recovers_a_pose_pinned_by_three_points(seed, yaw_deg):
    # The reference (the object where it is now) is up to 100 degrees off the goal about any axis, and then
    # turned by a quarter or half turn about the vertical: the multi-start over yaw must find the goal.
    rng = np.random.default_rng(seed)
    T_true = make_T(random_rotation(rng), rng.uniform(-0.5, 0.5, 3))
    pts = rng.uniform(-0.1, 0.1, (3, 3))
    # Three nearly collinear points leave the turn about their line ill-determined (seed 538: the triangle is
    # 4 mm wide; pose off by 2e-6 with the residuals met): the input, not the solver, fails. Keep 2 cm.
    assume(np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)[1] > 0.02)
    cs = ConstraintSet(tuple(PointPoint(p, T_true[:3, :3] @ p + T_true[:3, 3]) for p in pts), "test")
    R_ref = yaw_matrix(np.deg2rad(yaw_deg)) @ _turn(rng, np.deg2rad(100)) @ T_true[:3, :3]
    res = solve_pose(cs, np.eye(4), T_world_object_ref=make_T(R_ref, rng.uniform(-0.5, 0.5, 3)))
    assert res.satisfied and res.reachable is None
    assert np.abs(res.T_world_object - T_true).max() < 1e-6
    assert max(res.residuals.values()) < 1e-6


CATALOGUE = Catalogue(
    (
        ObjectEntry(
            name="card",
            aliases=(),
            bodies=("c",),
            root_body="c",
            kind="rigid",
            manipulable=True,
            regions=(Region("edge", "the contacts edge", ("c",)),),
        ),
        ObjectEntry(
            name="slot",
            aliases=(),
            bodies=("s",),
            root_body="s",
            kind="fixture",
            manipulable=False,
            regions=(Region("groove", "the slot's groove", ("s",)),),
        ),
    )
)
INSERT = Stage.model_validate(
    {
        "action": "insert",
        "active": {"name": "card", "region": "edge"},
        "passive": [{"name": "slot", "region": "groove"}],
    },
    context={"catalogue": CATALOGUE},
)


def _card_points() -> np.ndarray:
    """A 13 x 0.2 x 3 cm plate in its own frame (x along, z up, centred), the held object of the test."""
    g = np.meshgrid(np.linspace(-0.065, 0.065, 27), [-0.001, 0.001], np.linspace(-0.015, 0.015, 7), indexing="ij")
    return np.stack(g, -1).reshape(-1, 3)


@pytest.mark.parametrize("yaw_deg", [0.0, 35.0, -120.0])
def test_insertion_constraints_generated_from_a_known_pose_recover_it(yaw_deg):
    # The truth: the card's edge (its lowest line, 1.5 cm under its centre) 2 mm into a slot at p_slot, its
    # length along the slot. Groundings are what the camera would give; the constraints come from the rules.
    p_slot = np.array([0.55, -0.1, 0.021])
    axis = yaw_matrix(np.deg2rad(yaw_deg)) @ np.array([1.0, 0.0, 0.0])
    T_true = make_T(yaw_matrix(np.deg2rad(yaw_deg)), p_slot + np.array([0.0, 0.0, 0.015 - 0.002]))
    axes = np.stack([axis, np.cross([0, 0, 1.0], axis), [0, 0, 1.0]], axis=1)
    slot = Grounding(
        "slot",
        "groove",
        "the slot's groove",
        p_slot,
        axis,
        300,
        1,
        axes,
        np.array([0.068, 0.004, 0.005]),
        0.03,
        0.01,
        0.021,
    )
    held_at = make_T(yaw_matrix(0.7), np.array([0.4, 0.2, 0.3]))  # where the card is now (held)
    edge = Grounding(
        "card",
        "edge",
        "the contacts edge",
        held_at[:3, 3] + [0, 0, -0.012],
        held_at[:3, 0],
        60,
        1,
        held_at[:3, :3],
        np.array([0.065, 0.001, 0.003]),
        0.0,
        held_at[2, 3] - 0.015,
        0.0,
    )
    T_tcp_object = make_T(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 0.03]))  # TCP above, pointing down
    pts = _card_points()
    active = ActiveObject("card", held_at, T_tcp_object, pts, np.ones(len(pts)), 1, True, False, edge)
    anchors = build_anchors(active, [slot])
    cs = EmbeddedConstraintGenerator().generate(INSERT, anchors)
    assert [r.kind for r in cs.relations] == ["collinear", "point_plane", "parallel"]
    assert cs.satisfied(T_true) or cs.satisfied(T_true @ make_T(yaw_matrix(np.pi), np.zeros(3)))
    res = solve_pose(cs, T_tcp_object, T_world_object_ref=held_at)
    assert res.satisfied
    err = invert_T(T_true) @ res.T_world_object
    if err[0, 0] < 0:  # the card is symmetric here: either way round is the same insertion
        err = err @ make_T(yaw_matrix(np.pi), np.zeros(3))
    assert np.linalg.norm(err[:3, 3]) < 1e-5 and rotation_angle_rad(err[:3, :3], np.eye(3)) < 1e-4
    np.testing.assert_allclose(res.T_world_tcp, res.T_world_object @ invert_T(T_tcp_object), atol=1e-12)

    again = solve_pose(cs, T_tcp_object, T_world_object_ref=held_at, warm_start=res)
    assert again.starts == 1 and np.abs(again.T_world_object - res.T_world_object).max() < 1e-6


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(Simulation().model, IKConfig(max_restarts=0))  # reachable from the seed posture


def test_reachability_is_checked_with_the_arm(kin):
    down = np.diag([1.0, -1.0, -1.0])
    near = ConstraintSet((PointPoint([0, 0, 0], [0.55, 0.05, 0.2]),), "test")
    res = solve_pose(near, np.eye(4), T_world_object_ref=make_T(down, [0.5, 0, 0.3]), kinematics=kin)
    assert res.ok and res.reachable and res.q_rad is not None and res.joint_margin_rad is not None
    np.testing.assert_allclose(kin.fk(res.q_rad)[:3, 3], [0.55, 0.05, 0.2], atol=1e-3)
    far = ConstraintSet((PointPoint([0, 0, 0], [2.5, 0.0, 0.2]),), "test")
    res = solve_pose(far, np.eye(4), T_world_object_ref=make_T(down, [0.5, 0, 0.3]), kinematics=kin)
    assert not res.ok and not res.satisfied  # the reachability and workspace terms pull it back in reach


def test_one_episode_places_the_fish_with_the_solved_pose():
    """End to end on one seed: oracle grasp, method-side release pose, shared place primitive, referee."""
    from dualmanip.sim.execute_check import check_env, run_check

    env = check_env("block-placement")
    try:
        r = run_check(env, 0)
    finally:
        env.close()
    assert r.success, r.reason
    assert r.satisfied and r.reachable and len(r.solve_time_s) == 1


# -- the done-when measurement: 15 seeds per task (slow) ----------------------------------------------------------
# The general tasks must reach 14/15 (the done-when; measured 15/15 each). The assembly bars sit one under the
# rates measured when this was written (seeds 0-14: RAM 14/15, GPU 15/15, fan 13/15).
BARS = {
    "block-placement": 14,
    "snake-placement": 14,
    "toy-positioning": 14,
    "ram-insertion": 13,
    "gpu-insertion": 14,
    "fan-placement": 12,
}


@pytest.mark.slow
@pytest.mark.parametrize("task", list(BARS))
def test_solved_release_poses_complete_the_static_tasks(task):
    from dualmanip.sim.execute_check import check_rates

    (rate,) = check_rates([task], range(15))
    print(rate.line())
    assert rate.successes >= BARS[task], rate.line()
