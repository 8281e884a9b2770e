"""The relation set: each cost is zero exactly when its relation holds (property tests), inputs are validated,
and a VLM's constraint reply is data — validated, never executed."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dualmanip.errors import InvalidInputError, PlanValidationError, VLMOutputError
from dualmanip.geometry import make_T
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.semantic.anchors import ActiveObject, build_anchors, shape_up
from dualmanip.semantic.constraint_generation import (
    EmbeddedConstraintGenerator,
    VLMConstraintGenerator,
    constraint_json_schema,
    parse_constraint_reply,
)
from dualmanip.semantic.constraints import (
    RELATIONS,
    Above,
    Collinear,
    ConstraintSet,
    Inside,
    Parallel,
    Perpendicular,
    PointPlane,
    PointPoint,
)
from dualmanip.semantic.grounding import Grounding
from dualmanip.semantic.plan import Stage
from dualmanip.semantic.vlm import VLMClient, VLMConfig

ZERO = 1e-18  # m^2: "exactly zero" up to float rounding of a 4x4 transform
coord = st.floats(-0.5, 0.5, allow_nan=False)
vec3 = st.tuples(coord, coord, coord).map(np.array)
quat = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: np.linalg.norm(q) > 0.2)


def _R(q: tuple[float, ...]) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q) / np.linalg.norm(q)).as_matrix()


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _perp(v: np.ndarray) -> np.ndarray:
    """A unit vector at right angles to ``v``."""
    a = np.array([1.0, 0, 0]) if abs(v[0]) < 0.9 else np.array([0, 1.0, 0])
    return _unit(np.cross(v, a))


poses = st.tuples(quat, vec3).map(lambda qt: make_T(_R(qt[0]), qt[1]))
dirs = vec3.filter(lambda v: np.linalg.norm(v) > 0.05).map(_unit)


@settings(max_examples=30, deadline=None)
@given(T=poses, p=vec3, d=st.floats(0.0, 0.3), u=dirs, delta=st.floats(1e-3, 0.2))
def test_point_point_zero_iff_at_distance(T, p, d, u, delta):
    q = T[:3, :3] @ p + T[:3, 3] + d * u
    assert PointPoint(p, q, d).cost(T) < ZERO
    assert PointPoint(p, q + delta * u, d).cost(T) > 0.5 * delta**2  # moved straight away: off by delta


@settings(max_examples=30, deadline=None)
@given(T=poses, p=vec3, c=vec3, n=dirs, width=st.floats(0, 0.1), delta=st.floats(1e-3, 0.2))
def test_point_plane_zero_iff_inside_band(T, p, c, n, width, delta):
    s = float(n @ (T[:3, :3] @ p + T[:3, 3] - c))
    assert PointPlane(p, c, n, s - width, s + width).cost(T) < ZERO
    assert PointPlane(p, c, n, s + delta, s + delta + width).cost(T) == pytest.approx(delta**2, rel=1e-6)
    assert PointPlane(p, c, n, s - delta - width, s - delta).cost(T) == pytest.approx(delta**2, rel=1e-6)


@settings(max_examples=30, deadline=None)
@given(T=poses, a=dirs, theta=st.floats(0.01, np.pi - 0.01))
def test_parallel_zero_iff_aligned_up_to_its_symmetry(T, a, theta):
    Ra = T[:3, :3] @ a
    w = _perp(Ra)
    turned = np.cos(theta) * Ra + np.sin(theta) * w
    assert Parallel(a, Ra, fold=1).cost(T) < ZERO
    assert Parallel(a, -Ra, fold=1).cost(T) > 1e-4
    assert Parallel(a, -Ra, fold=2).cost(T) < ZERO
    assert Parallel(a, w, fold=4).cost(T) < ZERO
    assert Parallel(a, w, fold=2).cost(T) > 1e-4
    assert Parallel(a, turned, fold=1).cost(T) > 0
    assume(abs(theta - np.pi / 2) > 0.01)
    assert Parallel(a, turned, fold=2).cost(T) > 0
    assert Parallel(a, turned, fold=4).cost(T) > 0


@settings(max_examples=30, deadline=None)
@given(T=poses, a=dirs, theta=st.floats(0.0, np.pi))
def test_perpendicular_zero_iff_at_right_angles(T, a, theta):
    Ra = T[:3, :3] @ a
    w = _perp(Ra)
    assert Perpendicular(a, w).cost(T) < ZERO
    assume(abs(theta - np.pi / 2) > 1e-3)
    assert Perpendicular(a, np.cos(theta) * Ra + np.sin(theta) * w).cost(T) > 0


@settings(max_examples=30, deadline=None)
@given(T=poses, p=vec3, a=dirs, t=st.floats(-0.3, 0.3), off=st.floats(1e-3, 0.1), theta=st.floats(0.01, 1.5))
def test_collinear_zero_iff_on_the_line_and_parallel(T, p, a, t, off, theta):
    Ra, Tp = T[:3, :3] @ a, T[:3, :3] @ p + T[:3, 3]
    w = _perp(Ra)
    assert Collinear(p, a, Tp + t * Ra, Ra).cost(T) < ZERO
    assert Collinear(p, a, Tp + t * Ra, -Ra).cost(T) < ZERO  # a line has no sense
    assert Collinear(p, a, Tp + t * Ra + off * w, Ra).cost(T) == pytest.approx(off**2, rel=1e-6)
    assert Collinear(p, a, Tp, np.cos(theta) * Ra + np.sin(theta) * w).cost(T) > 0


@settings(max_examples=30, deadline=None)
@given(T=poses, p=vec3, h=st.floats(0.0, 0.1), r=st.floats(0.0, 0.05), u=dirs, delta=st.floats(1e-3, 0.1))
def test_above_zero_iff_over_the_target_in_the_height_band(T, p, h, r, u, delta):
    Tp = T[:3, :3] @ p + T[:3, 3]
    horiz = _unit(np.array([u[0], u[1], 0.0])) if np.hypot(u[0], u[1]) > 1e-3 else np.array([1.0, 0, 0])
    target = Tp - np.array([0, 0, h]) + 0.999 * r * horiz  # h above it, just inside the radius
    assert Above(p, target, h - 0.01, h + 0.01, r).cost(T) < ZERO
    assert Above(p, target, h + delta, h + delta + 0.05, r).cost(T) == pytest.approx(delta**2, rel=1e-6)
    far = Tp - np.array([0, 0, h]) + (r + delta) * horiz
    assert Above(p, far, h - 0.01, h + 0.01, r).cost(T) == pytest.approx(delta**2, rel=1e-6)


@settings(max_examples=30, deadline=None)
@given(T=poses, p=vec3, size=st.floats(0.01, 0.1), frac=vec3, delta=st.floats(1e-3, 0.1), q=quat)
def test_inside_zero_iff_within_the_cylinder_or_box(T, p, size, frac, delta, q):
    Tp = T[:3, :3] @ p + T[:3, 3]
    f = np.clip(frac, -0.49, 0.49)  # inside: at most 98 % of the way to every face
    R = _R(q)
    assert Inside(p, Tp - size * f * [1, 1, 0] / 1.5, "cylinder", size, size).cost(T) < ZERO
    assert Inside(p, Tp - R @ (2 * size * f), "box", half_extents_m=(size,) * 3, axes_world=R).cost(T) < ZERO
    out = Tp - np.array([0.0, 0.0, size + delta])  # below the cylinder's top by delta
    assert Inside(p, out, "cylinder", size, size).cost(T) == pytest.approx(delta**2, rel=1e-6)
    box_out = Tp - R @ np.array([size + delta, 0.0, 0.0])
    assert Inside(p, box_out, "box", half_extents_m=(size,) * 3, axes_world=R).cost(T) == pytest.approx(
        delta**2, rel=1e-6
    )


def test_relations_validate_their_inputs():
    with pytest.raises(InvalidInputError, match="finite"):
        PointPoint([np.nan, 0, 0], [0, 0, 0])
    with pytest.raises(InvalidInputError, match="direction"):
        Parallel([0, 0, 0], [0, 0, 1])
    with pytest.raises(InvalidInputError, match="weight"):
        Perpendicular([1, 0, 0], [0, 1, 0], weight=0.0)
    with pytest.raises(InvalidInputError, match="min_m <= max_m"):
        PointPlane([0, 0, 0], [0, 0, 0], [0, 0, 1], 0.1, 0.0)
    with pytest.raises(InvalidInputError, match="fold"):
        Parallel([1, 0, 0], [1, 0, 0], fold=3)  # type: ignore[arg-type]
    assert set(RELATIONS) == {"point_point", "point_plane", "parallel", "perpendicular", "collinear", "above", "inside"}


def test_constraint_set_sums_weights_and_labels_uniquely():
    T = np.eye(4)
    cs = ConstraintSet((PointPoint([0, 0, 0], [0.1, 0, 0], weight=2.0), PointPoint([0, 0, 0], [0, 0.2, 0])), "test")
    assert cs.total_cost(T) == pytest.approx(2 * 0.01 + 0.04)
    assert list(cs.violations(T)) == ["point_point", "point_point#1"]
    assert not cs.satisfied(T)


# -- anchors and generators on a synthetic scene --------------------------------------------------------------
def _grounding(
    name: str,
    region: str,
    point,
    *,
    axis=(1.0, 0.0, 0.0),
    top=0.1,
    base=0.0,
    support=0.0,
    half=(0.1, 0.1, 0.05),
    description="",
    skew=0.0,
):
    u = _unit(np.asarray(axis, float))
    axes = np.stack([u, np.cross([0, 0, 1.0], u), [0, 0, 1.0]], axis=1)
    return Grounding(
        name,
        region,
        description or region,
        np.asarray(point, float),
        u,
        500,
        2,
        axes,
        np.asarray(half),
        top,
        base,
        support,
        skew,
    )


def _active(points: np.ndarray, T_world_object=None, T_tcp_object=None, region=None) -> ActiveObject:
    T = np.eye(4) if T_world_object is None else T_world_object
    return ActiveObject(
        "widget",
        T,
        np.eye(4) if T_tcp_object is None else T_tcp_object,
        points,
        np.ones(len(points)),
        1,
        True,
        False,
        region,
    )


def _box_points(half) -> np.ndarray:
    g = np.stack(np.meshgrid(*[np.linspace(-h, h, 7) for h in half], indexing="ij"), -1).reshape(-1, 3)
    return g


CATALOGUE = Catalogue(
    (
        ObjectEntry(
            name="widget",
            aliases=(),
            bodies=("w",),
            root_body="w",
            kind="rigid",
            manipulable=True,
            regions=(Region("handle", "the handle", ("w",)),),
        ),
        ObjectEntry(
            name="tray",
            aliases=(),
            bodies=("t",),
            root_body="t",
            kind="fixture",
            manipulable=False,
            regions=(Region("seat", "the seat", ("t",)),),
        ),
    )
)


def _anchors():
    active = _active(_box_points((0.05, 0.02, 0.01)))
    seat = _grounding("tray", "seat", (0.5, 0.0, 0.02), top=0.025, base=0.0, support=0.02, half=(0.1, 0.06, 0.01))
    return build_anchors(active, [seat])


def _stage(action="place") -> Stage:
    return Stage.model_validate(
        {"action": action, "active": {"name": "widget"}, "passive": [{"name": "tray", "region": "seat"}]},
        context={"catalogue": CATALOGUE},
    )


def test_embedded_generator_places_on_a_seat_upright_and_aligned():
    cs = EmbeddedConstraintGenerator().generate(_stage(), _anchors())
    kinds = [r.kind for r in cs.relations]
    assert kinds == ["above", "parallel", "parallel"]
    T = make_T(np.eye(3), [0.5, 0.0, 0.02 + 0.01 + 0.002])  # bottom 2 mm above the seat, centred, aligned
    assert cs.satisfied(T)


GOOD = {
    "constraints": [
        {
            "relation": "above",
            "active_point": "active.bottom",
            "target_point": "passive0.support",
            "min_m": 0.001,
            "max_m": 0.003,
        },
        {"relation": "parallel", "active_axis": "active.up", "target_axis": "world.up", "fold": 1},
    ],
    "reason": "set it down on the seat, upright",
}


def test_a_vlm_reply_is_validated_into_relations():
    cs = parse_constraint_reply(GOOD, _anchors(), source="vlm:test")
    assert [r.kind for r in cs.relations] == ["above", "parallel"]
    assert cs.source == "vlm:test"
    schema = constraint_json_schema(_anchors())
    item = schema["properties"]["constraints"]["items"]
    assert set(item["required"]) == set(item["properties"])  # OpenAI strict mode
    assert "passive0.support" in item["properties"]["target_point"]["anyOf"][0]["enum"]


CODE = "__import__('os').system('touch /tmp/pwned')"


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"relation": CODE}, "unknown relation"),
        ({"relation": "eval"}, "unknown relation"),
        ({"active_point": "os.system('ls')"}, "unknown anchor"),
        ({"target_point": "active.bottom"}, "must be a point of the world frame"),
        ({"min_m": 0.5, "max_m": 0.1}, "greater than max_m"),
        ({"min_m": 1e9}, "less than or equal to 1"),
        ({"exec": "print(1)"}, "Extra inputs are not permitted"),
    ],
)
def test_bad_vlm_replies_are_rejected_with_the_reason(change, reason, tmp_path):
    bad = json.loads(json.dumps(GOOD))
    bad["constraints"][0].update(change)
    with pytest.raises(PlanValidationError, match=reason):
        parse_constraint_reply(bad, _anchors(), source="vlm:test")


class _CannedClient(VLMClient):
    """A real VLMClient whose transport returns canned replies (the retry and parse logic is the real one)."""

    def __init__(self, replies: list[str]) -> None:
        super().__init__(VLMConfig("http://127.0.0.1:9/v1", "canned", max_retries=1))
        self.replies, self.seen = list(replies), []

    def chat(self, messages, *, schema=None, name="reply"):  # type: ignore[override]
        self.seen.append(list(messages))
        return self.replies.pop(0)


def test_model_output_is_never_executed(tmp_path):
    marker = tmp_path / "pwned"
    code_reply = json.dumps(
        {"constraints": [{"relation": f"__import__('pathlib').Path('{marker}').touch()"}], "reason": "x"}
    )
    client = _CannedClient([code_reply, json.dumps(GOOD)])
    gen = VLMConstraintGenerator(client)
    image = np.zeros((24, 32, 3), np.uint8)
    cs = gen.generate(_stage(), _anchors(), image)
    assert not marker.exists()
    assert [r.kind for r in cs.relations] == ["above", "parallel"]
    assert gen.name == "vlm:canned"
    sent_back = client.seen[1][-1]["content"]
    assert "unknown relation" in sent_back  # the rejection reason went back to the model
    user = client.seen[0][1]["content"]
    assert user[1]["image_url"]["url"].startswith("data:image/png;base64,")

    client = _CannedClient([code_reply, "exec('import os')"])
    with pytest.raises(VLMOutputError):
        VLMConstraintGenerator(client).generate(_stage(), _anchors())
    assert not marker.exists()


class _FailingClient:
    config = None

    def chat_validated(self, *args, **kwargs):
        raise VLMOutputError("no JSON object in the reply")


def test_the_placement_falls_back_to_the_embedded_relations_when_the_model_fails():
    """A VLM constraint generator in the loop (the placement's): a failed call is a noted fallback to the
    embedded relations, and its time is metered as a model call (charged as measured)."""
    from dualmanip.methods.placement import _constraints
    from dualmanip.runtime.latency import MODEL_CALL, WorkMeter

    notes: list[str] = []
    meter = WorkMeter()
    got = _constraints(
        VLMConstraintGenerator(_FailingClient(), model_name="m"), _stage(), _anchors(), meter, notes.append
    )
    assert len(notes) == 1 and "using the embedded generator" in notes[0] and "no JSON object" in notes[0]
    assert meter.kinds == (f"{MODEL_CALL}constraints",)
    assert [r.kind for r in got.relations] == ["above", "parallel", "parallel"]
    assert got.source == EmbeddedConstraintGenerator().generate(_stage(), _anchors()).source


@settings(max_examples=40, deadline=None)
@given(tilt_deg=st.floats(0.0, 45.0), heading=st.floats(-np.pi, np.pi))
def test_a_tall_object_held_tilted_has_its_own_long_axis_for_up(tilt_deg, heading):
    axis = np.array(
        [
            np.sin(np.deg2rad(tilt_deg)) * np.cos(heading),
            np.sin(np.deg2rad(tilt_deg)) * np.sin(heading),
            np.cos(np.deg2rad(tilt_deg)),
        ]
    )
    R = Rotation.align_vectors([axis], [[0.0, 0.0, 1.0]])[0].as_matrix()
    points = _box_points((0.02, 0.025, 0.11)) @ R.T  # a figurine 22 cm tall, hanging tilted
    up = shape_up(points, np.ones(len(points)), np.array([0.0, 0.0, 1.0]))
    assert up is not None and np.degrees(np.arccos(np.clip(up @ axis, -1, 1))) < 0.5
    anchors = build_anchors(_active(points), own_up=True)
    assert np.allclose(anchors["active.up"], up)
    assert np.allclose(build_anchors(_active(points))["active.up"], [0.0, 0.0, 1.0])  # off: as it hangs


def test_a_lying_or_squat_object_keeps_the_world_up():
    up_now = np.array([0.0, 0.0, 1.0])
    lying = _box_points((0.11, 0.02, 0.025))  # long, but its long axis is level
    squat = _box_points((0.04, 0.04, 0.05))
    assert shape_up(lying, np.ones(len(lying)), up_now) is None
    assert shape_up(squat, np.ones(len(squat)), up_now) is None
