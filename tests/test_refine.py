"""The template-pose refinement (trimmed ICP from the network's estimate): properties on synthetic clouds."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dualmanip.geometric.refine import PartRefiner, RefineConfig, TemplateRefiner
from dualmanip.geometry import make_T, rotation_angle_rad, transform_points, yaw_matrix


def _box_surface(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points on an asymmetric box's surface (no symmetry for ICP to slide along), normalised units, and
    their outward normals."""
    half = np.array([1.6, 0.9, 0.5])
    p = rng.uniform(-1, 1, (n, 3)) * half
    axis = rng.integers(3, size=n)
    sign = np.sign(rng.uniform(-1, 1, n))
    p[np.arange(n), axis] = sign * half[axis]
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return p, normals


@settings(max_examples=25, deadline=None)
@given(
    point_to_plane=st.booleans(),
    seed=st.integers(0, 10_000),
    yaw=st.floats(-0.15, 0.15),
    shift=st.tuples(*[st.floats(-0.1, 0.1)] * 3),
    scale=st.floats(0.03, 0.2),
)
def test_refinement_undoes_a_small_pose_error_on_a_partial_noisy_view(point_to_plane, seed, yaw, shift, scale):
    """Start from a pose off by a few degrees and a tenth of the object's size; observe the top and two
    sides only (a partial view) with 1 % noise: the refined pose is within 1 degree and 2 % of the size —
    point-to-plane in its default 5 iterations, point-to-point in 30."""
    rng = np.random.default_rng(seed)
    tmpl, normals = _box_surface(1024, rng)
    iters = RefineConfig().iterations if point_to_plane else 30
    T_true = make_T(yaw_matrix(rng.uniform(-np.pi, np.pi)), rng.uniform(-1, 1, 3))
    T_true[:3, :3] *= scale  # T_world_norm is a similarity: the template's scale
    seen = tmpl[(tmpl[:, 2] > -0.49) & (tmpl[:, 0] > -1.59)]
    cloud = transform_points(T_true, seen + rng.normal(0, 0.01, seen.shape))
    T_start = T_true @ make_T(yaw_matrix(yaw), np.asarray(shift))
    T = TemplateRefiner(tmpl, normals, scale, RefineConfig(point_to_plane=point_to_plane, iterations=iters))(
        T_start, cloud
    )
    R, R_true = T[:3, :3] / scale, T_true[:3, :3] / scale
    assert np.rad2deg(rotation_angle_rad(R, R_true)) < 1.0
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.02 * scale


def test_refinement_keeps_the_templates_scale():
    rng = np.random.default_rng(0)
    tmpl, normals = _box_surface(512, rng)
    T = make_T(yaw_matrix(0.3), np.array([0.5, 0.0, 0.1]))
    T[:3, :3] *= 0.07
    out = TemplateRefiner(tmpl, normals, 0.07)(T, transform_points(T, tmpl))
    np.testing.assert_allclose(np.cbrt(np.linalg.det(out[:3, :3])), 0.07, rtol=1e-9)
    np.testing.assert_allclose(out, T, atol=1e-9)


def test_the_fits_rms_is_the_clouds_distance_to_the_posed_template():
    """``fit`` reports the refined pose's RMS distance (m) of the kept points to the template: zero for the
    template's own points, about the noise for a noisy copy, and the points it kept."""
    rng = np.random.default_rng(1)
    tmpl, normals = _box_surface(1024, rng)
    T = make_T(yaw_matrix(-0.4), np.array([0.2, 0.1, 0.0]))
    T[:3, :3] *= 0.05
    refiner = TemplateRefiner(tmpl, normals, 0.05)
    exact = refiner.fit(T, transform_points(T, tmpl))
    assert exact.rms_m < 1e-9 and exact.n_kept == len(tmpl)
    # 1 mm per axis at this scale: an RMS 3-D offset of √3 mm, of which the nearest template point takes some
    noisy = refiner.fit(T, transform_points(T, tmpl + rng.normal(0, 0.02, tmpl.shape)))
    assert 0.5e-3 < noisy.rms_m < np.sqrt(3) * 1e-3


def test_the_part_refinement_recovers_the_grasped_part_of_an_articulated_object():
    """Two boxes joined at a hinge: the torso (the grasped part) moves by a small pose error, the limb also
    swings 35 degrees about the hinge. The whole-template fit compromises between the two; refined again on
    the torso alone (`PartRefiner`), the pose is the torso's within 1 degree and 1 % of the size."""
    rng = np.random.default_rng(3)
    torso, n_t = _box_surface(700, rng)
    limb, n_l = _box_surface(500, rng)
    limb = limb * [0.5, 0.5, 1.2] + [0.0, 1.6, 0.0]  # a long thin box beside the torso (axis-aligned normals)
    tmpl = np.vstack([torso, limb])
    normals = np.vstack([n_t, n_l])
    is_torso = np.arange(len(tmpl)) < len(torso)
    hinge = np.array([0.0, 1.0, 0.5])
    swing = make_T(Rotation.from_euler("y", 35, degrees=True).as_matrix(), np.zeros(3))
    limb_posed = transform_points(make_T(np.eye(3), hinge) @ swing @ make_T(np.eye(3), -hinge), limb)
    scale = 0.05
    T_true = make_T(yaw_matrix(0.7), np.array([0.4, -0.2, 0.1]))
    T_true[:3, :3] *= scale
    posed = np.vstack([torso, limb_posed])
    seen = posed[posed[:, 2] > -0.45]  # the top and the sides
    cloud = transform_points(T_true, seen + rng.normal(0, 0.005, seen.shape))
    T_start = T_true @ make_T(yaw_matrix(0.05), np.array([0.05, -0.03, 0.02]))
    whole_refiner = TemplateRefiner(tmpl, normals, scale)
    whole = whole_refiner.fit(T_start, cloud)
    part = PartRefiner(whole_refiner, is_torso, margin_m=0.1 * scale).fit(whole, cloud)

    def errors(T: np.ndarray) -> tuple[float, float]:
        R, R_true = T[:3, :3] / scale, T_true[:3, :3] / scale
        return np.rad2deg(rotation_angle_rad(R, R_true)), float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])) / scale

    deg, shift = errors(part.T_world_norm)
    assert deg < 1.0 and shift < 0.01
    whole_deg, whole_shift = errors(whole.T_world_norm)  # the whole-template fit's compromise is far worse
    assert whole_deg > 5 * deg and whole_shift > 5 * shift


def test_a_hidden_part_leaves_the_whole_templates_pose():
    """No observed point near the part (it is out of view): the whole template's fit comes back unchanged."""
    rng = np.random.default_rng(4)
    tmpl, normals = _box_surface(800, rng)
    T = make_T(yaw_matrix(0.2), np.zeros(3))
    T[:3, :3] *= 0.05
    refiner = TemplateRefiner(tmpl, normals, 0.05)
    part_mask = tmpl[:, 0] > 1.0  # the +x end
    cloud = transform_points(T, tmpl[tmpl[:, 0] < 0.0])  # only the -x half is seen
    whole = refiner.fit(T, cloud)
    assert PartRefiner(refiner, part_mask, margin_m=0.005).fit(whole, cloud) is whole


def test_a_flat_patch_gives_the_minimum_norm_step():
    """A plane constrains three of the six directions (its normal's translation, two tilts): the step moves the
    patch onto the plane and not at all along the three it leaves free (in-plane slides, spin about the
    normal)."""
    from dualmanip.geometric.refine import _point_to_plane_step

    rng = np.random.default_rng(0)
    src = np.column_stack([rng.uniform(-1, 1, (300, 2)), np.full(300, 0.01)])
    dst = src + np.array([0.3, -0.2, -0.01])  # slid in the plane and dropped onto it
    n = np.tile([0.0, 0.0, 1.0], (300, 1))
    step, size = _point_to_plane_step(src, dst, n)
    np.testing.assert_allclose(step, make_T(np.eye(3), np.array([0.0, 0.0, -0.01])), atol=1e-12)
    assert size == pytest.approx(0.01)


@pytest.mark.parametrize("max_step", [None, 1.0])
def test_a_nearly_flat_patch_is_lifted_not_thrown_away(max_step):
    """A plane whose normals tilt by 1e-5 constrains its in-plane motion barely at all: the fit must leave those
    directions alone and only lift the plane onto the observation (noise 1 cm, 5 cm off). Before this was fixed
    the barely constrained directions took steps of tens of template units (a toy dev episode's pose went 212 m
    away)."""
    rng = np.random.default_rng(0)
    n = 400
    tmpl = np.c_[rng.uniform(-1, 1, (n, 2)), np.zeros(n)]
    normals = np.c_[rng.normal(0, 1e-5, (n, 2)), np.ones(n)]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    cloud = tmpl + np.array([0.0, 0.0, 0.05]) + rng.normal(0, 0.01, (n, 3))
    T = TemplateRefiner(tmpl, normals, 1.0, RefineConfig(max_step=max_step)).fit(np.eye(4), cloud).T_world_norm
    assert abs(T[2, 3] - 0.05) < 0.005 and np.linalg.norm(T[:2, 3]) < 0.01
    assert np.rad2deg(rotation_angle_rad(T[:3, :3], np.eye(3))) < 1.0


def test_a_diverging_step_is_not_taken():
    """A step over `max_step` ends the fit where it was (a far-off start whose matches all pull one way)."""
    rng = np.random.default_rng(1)
    tmpl, normals = _box_surface(512, rng)
    cloud = tmpl + np.array([0.0, 0.0, 3.0])  # three units above: every match pulls the box straight up
    free = TemplateRefiner(tmpl, normals, 1.0, RefineConfig(max_step=None)).fit(np.eye(4), cloud).T_world_norm
    held = TemplateRefiner(tmpl, normals, 1.0, RefineConfig(max_step=1.0)).fit(np.eye(4), cloud).T_world_norm
    assert np.linalg.norm(free[:3, 3]) > 1.0 and np.allclose(held, np.eye(4))
