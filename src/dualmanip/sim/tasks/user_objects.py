"""place-NAME-in-bowl, place-NAME-on-plate — the generic tasks of every user object (`dualmanip object add`).

Task description
    The user's object (a prepared mesh, :mod:`dualmanip.objects`) lies on the table; the robot picks it up
    and puts it into a flared bowl (floor radius 10 cm, 7 cm tall), or onto a flat plate (radius 10 cm,
    12 mm thick).
Randomisations
    Object position and heading; bowl or plate position (at least 27 cm from the object). Single-change:
    the object is dragged 5-20 cm and turned once the gripper comes near; continuous: it keeps sliding
    and turning until grasped (the shared perturber, as for every rigid task).
Success conditions
    Bowl: the object's centre of mass is inside the bowl's rim radius and below its rim, at rest, released.
    Plate: the centre of mass is over the plate (1 cm inside its edge), the object touches the plate and
    not the table, at rest, released.
"""

from __future__ import annotations

from typing import ClassVar, cast

import numpy as np

from dualmanip.objects.mjcf import body_name, object_xml
from dualmanip.objects.store import ObjectSpec
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.sim.perturbation import perturber_xml
from dualmanip.sim.tasks.base import Layout, SuccessResult, Task, TaskState
from dualmanip.sim.tasks.common import (
    BOWL_ENTRY,
    container_xml,
    down_grasp_in_body,
    drop_above,
    in_reach,
    level_grasp,
    nearest_symmetric,
    pos_attr,
    pose_xyz_yaw,
    sample_separated,
)
from dualmanip.sim.world import SceneExtras
from dualmanip.types import FloatArray

BOWL_RADIUS_M, BOWL_HEIGHT_M, BOWL_FLARE_RAD, BOWL_WALL_M = 0.10, 0.07, 0.3, 0.006
BOWL_RIM_M = BOWL_RADIUS_M + BOWL_HEIGHT_M * np.tan(BOWL_FLARE_RAD) - BOWL_WALL_M / 2  # inner radius at the rim
PLATE_RADIUS_M, PLATE_THICK_M = 0.10, 0.012
FINGERS = ("finger_left_body", "finger_right_body", "gripper")


class _UserObjectTask(Task):
    """Shared by both generic tasks; subclasses made per object by :func:`tasks_for`."""

    spec: ClassVar[ObjectSpec]
    fixture: ClassVar[str]  # "bowl" | "plate"
    category = "general"

    @property
    def body(self) -> str:
        return body_name(self.spec)

    def catalogue(self) -> Catalogue:
        s = self.spec
        if s.grasp_region is not None:
            grasp = Region("grasp", f"the part of the {s.display} to hold", (self.body,), s.grasp_region)
        else:
            grasp = Region("body", f"the {s.display}'s body", (self.body,))
        entry = ObjectEntry(
            name=s.display,
            aliases=tuple(dict.fromkeys((s.name, *s.aliases, "object"))),
            bodies=(self.body,),
            root_body=self.body,
            kind="rigid",
            manipulable=True,
            regions=(grasp,),
            description=s.description,
        )
        if self.fixture == "bowl":
            fixture = BOWL_ENTRY
        else:
            fixture = ObjectEntry(
                name="plate",
                aliases=("dish", "tray", "saucer"),
                bodies=("plate",),
                root_body="plate",
                kind="fixture",
                manipulable=False,
                regions=(Region("top", "the flat top of the plate", ("plate",)),),
                description="a flat round white plate",
            )
        return Catalogue((entry, fixture))

    def sample_layout(self, rng: np.random.Generator, seed: int) -> Layout:
        obj_xy, fix_xy = sample_separated(rng, 2, 0.27, margin_m=0.05)
        return Layout(
            seed,
            {
                self.body: pose_xyz_yaw(obj_xy[0], obj_xy[1], 0.001, rng.uniform(-np.pi, np.pi)),
                self.fixture: pose_xyz_yaw(fix_xy[0], fix_xy[1], 0.0, 0.0),
            },
        )

    def scene(self, layout: Layout) -> SceneExtras:
        ox = object_xml(self.spec, layout.poses[self.body])
        if self.fixture == "bowl":
            fixture = container_xml(
                "bowl",
                layout.poses["bowl"],
                radius_m=BOWL_RADIUS_M,
                height_m=BOWL_HEIGHT_M,
                wall_m=BOWL_WALL_M,
                flare_rad=BOWL_FLARE_RAD,
                rgba="0.92 0.92 0.9 1",
            )
        else:
            fixture = (
                f'<body name="plate" pos="{pos_attr(layout.poses["plate"])}">'
                f'<geom name="plate_disc" type="cylinder" pos="0 0 {PLATE_THICK_M / 2:.4g}" '
                f'size="{PLATE_RADIUS_M:.4g} {PLATE_THICK_M / 2:.4g}" rgba="0.95 0.95 0.93 1"/></body>'
            )
        pw, pe = perturber_xml(self.body)
        return SceneExtras(assets=ox.assets, worldbody=ox.body + fixture + pw, equality=pe, files=ox.files)

    def perturbation_valid(self, layout: Layout, new_pos_world_m: FloatArray) -> bool:
        c = layout.poses[self.fixture][:2, 3]
        far = np.linalg.norm(new_pos_world_m[:2] - c) > BOWL_RIM_M + 0.1
        return cast(bool, far and in_reach(new_pos_world_m[:2], 0.03))

    def _com(self, state: TaskState) -> FloatArray:
        i = state.body_id(self.body)
        return cast(FloatArray, state.data.xipos[i].copy())

    def check_success(self, state: TaskState) -> SuccessResult:
        p, c = self._com(state), state.pos(self.fixture)
        r = float(np.linalg.norm(p[:2] - c[:2]))
        d = self.spec.display
        if self.fixture == "bowl":
            if r > BOWL_RIM_M:
                return SuccessResult(False, f"the {d} is {100 * r:.1f} cm from the bowl's axis", "placement off")
            if p[2] - c[2] > BOWL_HEIGHT_M:
                return SuccessResult(False, f"the {d} rests above the bowl's rim", "on the rim")
        else:
            if r > PLATE_RADIUS_M - 0.01:
                return SuccessResult(False, f"the {d} is {100 * r:.1f} cm from the plate's centre", "placement off")
            if not state.in_contact((self.body,), ("plate",)) or state.in_contact((self.body,), ("world",)):
                return SuccessResult(False, f"the {d} does not rest on the plate alone", "on the rim")
        if state.in_contact((self.body,), FINGERS):
            return SuccessResult(False, f"the {d} is still in the gripper", "not released")
        if state.speed(self.body) > 0.05:
            return SuccessResult(False, f"the {d} is still moving", "still moving")
        return SuccessResult(True, f"the {d} is {'in the bowl' if self.fixture == 'bowl' else 'on the plate'}")

    # -- oracle ---------------------------------------------------------------------------------------
    def oracle_grasp(self, state: TaskState) -> FloatArray:
        return top_down_grasp(state, self.spec)

    def oracle_place(self, state: TaskState, T_world_tcp: FloatArray, T_tcp_object: FloatArray) -> FloatArray:
        c = state.pos(self.fixture)
        if self.fixture == "bowl":
            return drop_above(c + np.array([0.0, 0.0, BOWL_HEIGHT_M + 0.03]), T_world_tcp, T_tcp_object)
        return drop_above(c + np.array([0.0, 0.0, PLATE_THICK_M + 0.015]), T_world_tcp, T_tcp_object)


def top_down_grasp(state: TaskState, spec: ObjectSpec) -> FloatArray:
    """Privileged: top-down at the grasp region's centre (or the object's middle), closing across its
    narrower side, the pads 3 mm above the table."""
    ext = np.asarray(spec.extents_m)
    centre = np.array([0.0, 0.0, ext[2] / 2])
    if spec.grasp_region is not None:
        centre = np.asarray(spec.grasp_region[0], float)
    T_world_obj = state.T_world(body_name(spec))
    centre[2] = max(centre[2], 0.022 - T_world_obj[2, 3])
    closing = np.array([1.0, 0.0, 0.0]) if ext[0] < ext[1] else np.array([0.0, 1.0, 0.0])
    T = level_grasp(T_world_obj @ down_grasp_in_body(centre, closing))
    return nearest_symmetric(T, state.T_world("gripper"))


def tasks_for(spec: ObjectSpec) -> list[type[Task]]:
    """The two generic task classes of one user object."""
    out: list[type[Task]] = []
    for fixture, relation in (("bowl", "in"), ("plate", "on")):
        out.append(
            type(
                f"Place_{spec.name}_{relation}_{fixture}",
                (_UserObjectTask,),
                {
                    "name": f"place-{spec.name}-{relation}-{fixture}",
                    "instruction": f"place the {spec.display} {relation} the {fixture}",
                    "active_object": spec.display,
                    "spec": spec,
                    "fixture": fixture,
                    "__doc__": _UserObjectTask.__doc__,
                },
            )
        )
    return out
