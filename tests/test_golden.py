"""Golden outputs of every shipped correspondence checkpoint (regression of the network's numbers).

Regenerate after retraining (and say so in the commit):
    .venv/bin/python -m dualmanip.geometric.evaluation.golden --write
"""

import numpy as np
import pytest

from dualmanip.geometric.checkpoint import CHECKPOINT_DIR, load_checkpoint
from dualmanip.geometric.correspondence import CorrespondenceConfig
from dualmanip.geometric.evaluation import object_kind
from dualmanip.geometric.evaluation.golden import GOLDEN_DIR, T_KNOWN, run_golden
from dualmanip.geometric.evaluation.references import AffinityReadOut, CanonicalReadOut
from dualmanip.geometric.readout import ReadOutConfig, RigidConfig
from dualmanip.geometric.refine import RefineConfig
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig
from dualmanip.geometry import make_T, rotation_angle_rad, transform_points, yaw_matrix

SHIPPED = sorted(CHECKPOINT_DIR.glob("*.pt"))


def test_checkpoints_are_shipped():
    assert SHIPPED, "no correspondence checkpoints in src/dualmanip/assets/checkpoints"


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_checkpoint_reproduces_its_golden_output(path):
    golden = GOLDEN_DIR / f"{path.stem}.npz"
    assert golden.exists(), (
        f"no golden output for {path.name}: run python -m dualmanip.geometric.evaluation.golden --write"
    )
    want = np.load(golden)
    got = run_golden(load_checkpoint(path))
    np.testing.assert_allclose(got["points"], want["points"], atol=1e-9)
    assert np.mean(got["argmax"] == want["argmax"]) > 0.98
    np.testing.assert_allclose(got["T_world_tmpl"], want["T_world_tmpl"], atol=1e-4)


# The toy is nearly front/back symmetric seen from above: from a single cold start the network's best
# heading is the 180-degree twin (measured 179.4 deg off). At run time the tracker keeps one heading from
# frame to frame, so transfer stays consistent, but a cold start cannot tell the two apart. Known weakness.
# The graphics card (1500 steps): from the upper half of a flat board the recovered pose slides 20 mm
# along the board (3.3 deg) — measured, a known weakness of that checkpoint.
# The soft snake (3000 steps, normals as input): this input keeps the tube's underside (points down to 3.7 cm
# below the template's centre), which no camera above sees and no training view holds; turned toward the
# camera above, those points' normals point inward. Measured 7.5 deg / 10.6 mm. On the points whose surface
# faces that camera (back faces culled) it recovers the motion within 2.6 deg / 1.8 mm.
KNOWN_BAD = {
    "ultraman_toy": "180-degree front/back ambiguity from a cold start",
    "graphics_card": "flat board: the pose from its upper half slides ~20 mm along the board",
    "soft_snake": "the input's unseeable underside has inward normals: the pose slides ~11 mm",
}
RIGID_CASES = [
    pytest.param(p, marks=pytest.mark.xfail(strict=True, reason=KNOWN_BAD[p.stem])) if p.stem in KNOWN_BAD else p
    for p in SHIPPED
]


@pytest.mark.parametrize("path", RIGID_CASES, ids=lambda p: p.stem)
def test_shipped_checkpoint_recovers_a_known_rigid_motion_of_its_template(path):
    # Measured (seen from above, 512 points): block fish 1.5 deg / 0.9 mm (the soft snake's 1200-step checkpoint
    # without normals: 5.1 deg / 0.2 mm).
    # The target is 1 deg / 1 mm; these bounds guard against regressions, not that target.
    T = run_golden(load_checkpoint(path))["T_world_tmpl"]
    assert np.rad2deg(rotation_angle_rad(T[:3, :3], T_KNOWN[:3, :3])) < 8.0
    assert np.linalg.norm(T[:3, 3] - T_KNOWN[:3, 3]) < 0.003


NORMALS = [p for p in SHIPPED if load_checkpoint(p).net.cfg.normals]


@pytest.mark.parametrize("path", NORMALS, ids=lambda p: p.stem)
def test_a_normals_checkpoint_recovers_a_known_rigid_motion_from_what_a_camera_sees(path):
    """What a camera above sees: the moved template's points whose surface faces it (back faces culled), so
    every normal is an outward one (soft snake: measured 2.6 deg / 1.8 mm)."""
    from dualmanip.geometric.evaluation.golden import CAMERA_M
    from dualmanip.geometric.preprocess import PreprocessConfig
    from dualmanip.geometric.template import normalizer

    ck = load_checkpoint(path)
    pts = transform_points(T_KNOWN, ck.template.points_m)
    seen = pts[np.einsum("ni,ni->n", ck.template.normals @ T_KNOWN[:3, :3].T, CAMERA_M - pts) > 0]
    path_ = GeometricPath(
        ck, TrackerConfig(correspondence=CorrespondenceConfig(preprocess=PreprocessConfig(n_points=512))), seed=0
    )
    T = path_.engine.correspond(seen, CAMERA_M)[0].T_world_norm @ np.linalg.inv(normalizer(ck.template))
    assert np.rad2deg(rotation_angle_rad(T[:3, :3], T_KNOWN[:3, :3])) < 8.0
    assert np.linalg.norm(T[:3, 3] - T_KNOWN[:3, 3]) < 0.003


@pytest.mark.parametrize("hidden_contact_m", [0.0, None])
def test_unseen_contacts_are_read_from_the_adapted_template(hidden_contact_m):
    """A contact with no observed point within ``hidden_contact_m`` (canonical distance) is placed where the
    adapted template P̂_ref puts its template point; None keeps every contact on an observed point."""
    from dualmanip.geometric.transfer import contacts_from_grasp

    ck = load_checkpoint(CHECKPOINT_DIR / "block_fish.pt")
    pts, c = ck.template.points_m, ck.template.center_m
    T_grasp = T_KNOWN @ make_T(np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]), c)  # closing along the width
    source = transform_points(T_KNOWN, pts)
    path = GeometricPath(ck, seed=0, readout=CanonicalReadOut(ck.template, hidden_contact_m=hidden_contact_m))
    path.set_grasp(source, T_grasp, contacts_from_grasp(T_grasp, source))
    res = path.update(transform_points(make_T(yaw_matrix(0.2), np.array([0.01, 0.02, 0.0])), source))
    assert res.from_template is not None and res.contacts_world_m is not None and path.last is not None
    adapted = path.last.adapted_m
    assert adapted is not None and adapted.shape == pts.shape
    if hidden_contact_m is None:
        assert not res.from_template.any()
        assert all(np.min(np.linalg.norm(path.last.points_m - p, axis=1)) < 1e-9 for p in res.contacts_world_m)
    else:
        assert res.from_template.all()
        np.testing.assert_allclose(res.contacts_world_m, adapted[path.readout.m_s])  # type: ignore[attr-defined]


@pytest.mark.parametrize("refine", [None, RefineConfig()], ids=["network-pose", "refined"])
def test_rigid_readout_carries_the_contacts_by_the_template_pose(refine):
    """``transfer="rigid"``: both contacts move with the template's estimated pose between the source and
    this frame — the network's own (``refine=None``), or that pose refined by ICP on the frame's cloud — so a
    rigid motion of the object moves them with it."""
    from dualmanip.geometric.transfer import contacts_from_grasp

    ck = load_checkpoint(CHECKPOINT_DIR / "block_fish.pt")
    pts, c = ck.template.points_m, ck.template.center_m
    T_grasp = T_KNOWN @ make_T(np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]), c)
    source = transform_points(T_KNOWN, pts)
    contacts = contacts_from_grasp(T_grasp, source)
    path = GeometricPath(
        ck, TrackerConfig(readout=ReadOutConfig(name="rigid", rigid=RigidConfig(refine=refine))), seed=0
    )
    T_s = path.set_grasp(source, T_grasp, contacts).T_world_norm
    centre = source.mean(axis=0)  # a 0.2 rad turn about the object's own centre and a 2 cm slide
    motion = make_T(yaw_matrix(0.2), centre - yaw_matrix(0.2) @ centre + np.array([0.01, 0.02, 0.0]))
    res = path.update(transform_points(motion, source))
    assert res.ok and res.from_template is not None and res.from_template.all() and path.last is not None
    err = np.linalg.norm(res.contacts_world_m - transform_points(motion, contacts), axis=1).max()
    if refine is None:
        estimated = path.last.T_world_norm @ np.linalg.inv(T_s)
        np.testing.assert_allclose(res.contacts_world_m, transform_points(estimated, contacts), atol=1e-9)
        assert err < 0.006  # measured 3.1 and 3.4 mm (block fish checkpoint, whole-surface cloud)
    else:  # the cloud is the template's own points moved: the refinement recovers the motion exactly …
        assert err < 1e-6
        # … and the confidence is the refined fit's (RMS ≈ 0), not the network's soft-correspondence residual
        assert res.confidence > 0.99 > 0.5 ** (res.residual_m / ReadOutConfig().confidence_halving_m)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_auto_readout_is_rigid_part_rigid_or_deform_by_the_objects_kind(path):
    from dataclasses import replace

    from dualmanip.sim.tasks.registry import get_task

    ck = load_checkpoint(path)
    task = get_task(ck.extra["task"])
    kind = task.catalogue().get(ck.object).kind
    expected = {"rigid": "rigid", "articulated": "part-rigid"}.get(kind, "deform")
    assert GeometricPath(ck, kind=kind).transfer == expected  # the kind from the catalogue, as a method sees it
    assert object_kind(ck) == kind and object_kind(replace(ck, extra={})) is None
    assert GeometricPath(ck).transfer == "rigid"  # no kind given
    assert GeometricPath(ck, readout=AffinityReadOut(ck.template)).transfer == "affinity"


def test_part_rigid_readout_refines_on_the_grasped_part_only():
    """The toy, grasped on its torso: "part-rigid" builds the torso's refinement (the geoms of the contacts'
    template points, a strict subset of the figure) at set_grasp and carries the contacts by the torso's
    pose, which, for a rigid motion of the whole figure, is the motion itself."""
    from dualmanip.geometric.transfer import contacts_from_grasp

    ck = load_checkpoint(CHECKPOINT_DIR / "ultraman_toy.pt")
    pts, c = ck.template.points_m, ck.template.center_m
    T_grasp = T_KNOWN @ make_T(np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]]), c)  # pads on chest and back
    source = transform_points(T_KNOWN, pts)
    contacts = contacts_from_grasp(T_grasp, source)
    path = GeometricPath(ck, TrackerConfig(readout=ReadOutConfig(name="part-rigid")), seed=0)
    path.set_grasp(source, T_grasp, contacts)
    part = path.readout.part  # type: ignore[attr-defined]
    assert part is not None and 0 < part.mask.sum() < len(pts)
    local = transform_points(np.linalg.inv(T_KNOWN), contacts)  # the contacts in the template's frame
    touched = {int(ck.template.geom_ids[np.argmin(np.linalg.norm(pts - p, axis=1))]) for p in local}
    assert set(ck.template.geom_ids[part.mask].tolist()) == touched
    centre = source.mean(axis=0)
    motion = make_T(yaw_matrix(0.2), centre - yaw_matrix(0.2) @ centre + np.array([0.01, 0.02, 0.0]))
    res = path.update(transform_points(motion, source))
    assert res.ok and res.contacts_world_m is not None
    assert np.linalg.norm(res.contacts_world_m - transform_points(motion, contacts), axis=1).max() < 1e-4
    path.reset()
    assert path.readout.part is None  # type: ignore[attr-defined]


@pytest.mark.parametrize("gate", [0.15, None], ids=["gated", "ungated"])
def test_a_frame_that_barely_sees_the_grasped_part_is_not_passed_on(gate):
    """The toy grasped on its torso, then a frame that sees the rest of the figure but under a tenth of the torso:
    a part seen that little is fitted confidently and wrongly (the toy's dev episodes), so the frame is refused
    with its reason — unless the check is off (`min_part_coverage=None`)."""
    from dualmanip.geometric.transfer import contacts_from_grasp

    ck = load_checkpoint(CHECKPOINT_DIR / "ultraman_toy.pt")
    pts, c = ck.template.points_m, ck.template.center_m
    T_grasp = T_KNOWN @ make_T(np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]]), c)
    source = transform_points(T_KNOWN, pts)
    contacts = contacts_from_grasp(T_grasp, source)
    path = GeometricPath(
        ck, TrackerConfig(readout=ReadOutConfig(rigid=RigidConfig(min_part_coverage=gate))), kind="articulated"
    )
    path.set_grasp(source, T_grasp, contacts)
    part = path.readout.part  # type: ignore[attr-defined]
    assert part is not None
    torso = np.flatnonzero(part.mask)
    hidden = np.setdiff1d(torso, torso[:: len(torso) // max(1, len(torso) // 12)][:12])  # 12 torso points stay
    res = path.update(np.delete(source, hidden, axis=0))
    if gate is None:
        assert res.ok, res.reason
    else:
        assert not res.ok and "grasped part" in res.reason
        assert res.contacts_world_m is not None  # what it would have done, for recordings


def test_part_rigid_seeds_the_part_fit_with_a_shorter_whole_fit():
    toy, block = (load_checkpoint(CHECKPOINT_DIR / f"{n}.pt") for n in ("ultraman_toy", "block_fish"))
    toy_path = GeometricPath(toy, kind="articulated")
    assert toy_path.transfer == "part-rigid" and toy_path.readout.refiner.cfg.iterations == 3  # type: ignore[attr-defined]
    whole = TrackerConfig(readout=ReadOutConfig(rigid=RigidConfig(part_whole_iterations=None)))
    assert GeometricPath(toy, whole, kind="articulated").readout.refiner.cfg.iterations == 5  # type: ignore[attr-defined]
    block_path = GeometricPath(block, kind="rigid")
    assert block_path.readout.refiner.cfg.iterations == RefineConfig().iterations  # type: ignore[attr-defined]
