"""What the two card-insertion tasks share: a part upright in a stand beside the chassis, and its slot.

:class:`InsertionTask` is the base of ``ram-insertion`` and ``gpu-insertion``: the part stands in a grooved
stand (``<part>_stand``) placed clear of the chassis, the robot grasps it from above and inserts it into a
motherboard slot. The base holds the layout (chassis pose, the stand clear of it at the slot's heading
±30°, the part seated in the stand's groove), the stand's MJCF (a foot plate and the groove), the
catalogue entries of the stand and the slot, the perturbation (a person nudges the stand; the part rides
along), the success check and the oracle's release (:class:`~dualmanip.sim.tasks.pc_chassis.Insertion`).
A subclass gives the part itself: its geometry, its catalogue entry, its grasp.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from dualmanip.geometry import make_T
from dualmanip.scene import ObjectEntry, Region
from dualmanip.sim.perturbation import perturber_xml
from dualmanip.sim.tasks.base import Layout, SuccessResult, Task, TaskState
from dualmanip.sim.tasks.common import pos_attr, pose_xyz_yaw, quat_attr
from dualmanip.sim.tasks.pc_chassis import (
    Insertion,
    SlotSpec,
    chassis_assets,
    chassis_xml,
    placeable_xy,
    sample_chassis_pose,
    sample_clear_xy,
    slot_geoms,
)
from dualmanip.sim.world import SceneExtras
from dualmanip.types import FloatArray


class InsertionTask(Task):
    category = "assembly"
    insertion: ClassVar[Insertion]  # the part, its slot and the success rule
    part_body: ClassVar[str]  # the part's root body ("ram", "gpu"); its stand is "<part_body>_stand"
    stand_slot: ClassVar[SlotSpec]  # the stand's groove
    stand_foot_half_m: ClassVar[tuple[float, float, float]]
    stand_groove_mass_kg: ClassVar[str]  # MJCF number, as written
    slot_yaw_offset_rad: ClassVar[float] = 0.0  # the slot's heading from the chassis' x axis

    @property
    def stand_body(self) -> str:
        return f"{self.part_body}_stand"

    @classmethod
    def stand_radius_m(cls) -> float:
        return float(np.hypot(*cls.stand_foot_half_m[:2]))

    @classmethod
    def part_in_stand(cls, T_world_stand: FloatArray) -> FloatArray:
        """Where the part stands in its stand: edge frame 0.5 mm above the groove floor."""
        lift = cls.stand_slot.housing_m - cls.stand_slot.depth_m + 5e-4
        return T_world_stand @ make_T(np.eye(3), np.array([0.0, 0.0, lift]))

    # -- catalogue ----------------------------------------------------------------------------------
    def part_region(
        self, name: str, description: str, centre: tuple[float, float, float], half: tuple[float, float, float]
    ) -> Region:
        """A named part of the part: its root body cut by a box (centre, half extents; the part's frame, m)."""
        return Region(name, description, (self.part_body,), (centre, half))

    def stand_entry(self, name: str, aliases: tuple[str, ...], what: str, description: str) -> ObjectEntry:
        return ObjectEntry(
            name=name,
            aliases=aliases,
            bodies=(self.stand_body,),
            root_body=self.stand_body,
            kind="rigid",
            manipulable=False,
            regions=(Region("groove", f"the groove the {what} stands in", (self.stand_body,)),),
            description=description,
        )

    def slot_entry(self, name: str, aliases: tuple[str, ...], description: str) -> ObjectEntry:
        body = self.insertion.slot_body
        return ObjectEntry(
            name=name,
            aliases=aliases,
            bodies=(body,),
            root_body=body,
            kind="fixture",
            manipulable=False,
            regions=(Region("groove", "the slot's groove between the rails", (body,)),),
            description=description,
        )

    # -- layout and scene ---------------------------------------------------------------------------
    def sample_layout(self, rng: np.random.Generator, seed: int) -> Layout:
        T_chassis = sample_chassis_pose(rng)
        xy = sample_clear_xy(rng, T_chassis, self.stand_radius_m())
        slot_yaw = float(np.arctan2(T_chassis[1, 0], T_chassis[0, 0])) + self.slot_yaw_offset_rad
        T_stand = pose_xyz_yaw(xy[0], xy[1], 0.0005, slot_yaw + rng.uniform(-np.pi / 6, np.pi / 6))
        return Layout(
            seed, {"pc_chassis": T_chassis, self.stand_body: T_stand, self.part_body: self.part_in_stand(T_stand)}
        )

    def stand_xml(self, T_world_stand: FloatArray, extra: str = "") -> str:
        """The stand: a foot plate and the groove (smooth plastic, whose friction wins: an off-centre grip
        slides the part out, not the stand up), plus ``extra`` geoms."""
        b, foot = self.stand_body, self.stand_foot_half_m
        groove_attrs = f'material="{b}_mat" mass="{self.stand_groove_mass_kg}" priority="1" friction="0.3 0.005 0.0001"'
        groove = slot_geoms(b, self.stand_slot, groove_attrs, (0, 0, self.stand_slot.housing_m))
        return f"""
    <body name="{b}" pos="{pos_attr(T_world_stand)}" quat="{quat_attr(T_world_stand)}">
      <freejoint name="{b}_free"/>
      <geom name="{b}_foot" type="box" pos="0 0 {foot[2]}" size="{foot[0]} {foot[1]} {foot[2]}"
            material="{b}_mat" mass="0.6" friction="0.9 0.01 0.001"/>
      {groove}{extra}
    </body>"""

    def insertion_scene(self, layout: Layout, part_xml: str, stand_extra: str, assets: str) -> SceneExtras:
        """The chassis, the stand, the part and the perturber, with the chassis' and the part's assets."""
        stand = self.stand_xml(layout.poses[self.stand_body], stand_extra)
        pw, pe = perturber_xml(self.stand_body)
        return SceneExtras(
            assets=chassis_assets() + assets,
            worldbody=chassis_xml(layout.poses["pc_chassis"]) + stand + part_xml + pw,
            equality=pe,
        )

    # -- perturbation, referee, oracle --------------------------------------------------------------
    def perturbation_body(self) -> str:
        return self.stand_body  # a person nudges the stand; the part rides along in it

    def perturbation_valid(self, layout: Layout, new_pos_world_m: FloatArray) -> bool:
        return placeable_xy(layout.poses["pc_chassis"], new_pos_world_m[:2], self.stand_radius_m())

    def check_success(self, state: TaskState) -> SuccessResult:
        return self.insertion.result(state)

    def oracle_place(self, state: TaskState, T_world_tcp: FloatArray, T_tcp_object: FloatArray) -> FloatArray:
        return self.insertion.release(state, T_world_tcp, T_tcp_object)
