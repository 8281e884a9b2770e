"""ram-insertion — "insert the memory module into the RAM slot".

Task description
    A DDR4 memory module (133 x 31 x 4.5 mm, 30 g: green 1.3 mm PCB, eight black chips a side, gold
    contacts) stands upright in a RAM stand (a DIMM-like holder, 2.5 mm clearance) beside an open PC
    chassis. The robot grasps its top edge from above, across its thickness, carries it over the chassis
    and inserts it straight down into the motherboard's DIMM slot (groove 8 mm deep, 2.0 mm total
    clearance across, 3 mm along, 1 mm lead-in chamfers; latch towers 20 mm tall guide both ends).
    Why upright in a stand: a 4 mm plate lying flat cannot be pinched by 38 mm long pads without
    hitting the table, and a parallel gripper cannot turn it 90 degrees in hand; standing in a stand it
    is grasped top-down and needs only a yaw turn to line up with the slot, as a technician would do.
Randomisations
    Chassis position (+-5 cm) and heading (+-15 deg); stand position (clear of the chassis, in reach) and
    heading (parallel to the slot +-30 deg). Single-change: the stand (with the module in it) is slid
    5-20 cm and turned up to 90 deg once the gripper comes near. Continuous: the stand keeps sliding and
    turning until the module is grasped.
Success conditions
    The module's contact edge is in the slot (within the slot's clearance across and along), at least
    70 % of the slot depth deep at its shallower end, tilted less than 5 deg from the slot's axis (the
    slot has no key, so either way round counts), at rest, and out of the gripper.
"""

from __future__ import annotations

import numpy as np

from dualmanip.scene import Catalogue, ObjectEntry
from dualmanip.sim.tasks.base import Layout, TaskState
from dualmanip.sim.tasks.common import down_grasp_in_body, level_grasp, nearest_symmetric, pos_attr, quat_attr
from dualmanip.sim.tasks.insertion import InsertionTask
from dualmanip.sim.tasks.pc_chassis import (
    DIMM_SLOT,
    RAM_LENGTH_M,
    RAM_PCB_M,
    RAM_SLOT_BODY,
    Insertion,
    SlotSpec,
    chassis_entry,
)
from dualmanip.sim.tasks.registry import register_task
from dualmanip.sim.world import SceneExtras
from dualmanip.types import FloatArray

RAM_HEIGHT_M = 0.03125
CHIP_M = 0.0016  # chip package on each side: 4.5 mm in all
# The stand: a foot plate and a DIMM-like groove a little looser than the real slot.
STAND_SLOT = SlotSpec(RAM_LENGTH_M + 0.004, RAM_PCB_M + 0.0025, 0.008, 0.025, end_m=0.004, tower_m=0.018)
INSERTION = Insertion("memory module", "ram", RAM_SLOT_BODY, "RAM slot", DIMM_SLOT, RAM_LENGTH_M, RAM_PCB_M, True)


@register_task
class RamInsertion(InsertionTask):
    name = "ram-insertion"
    instruction = "insert the memory module into the RAM slot"
    active_object = "memory module"
    insertion = INSERTION
    part_body = "ram"
    stand_slot = STAND_SLOT
    stand_foot_half_m = (0.08, 0.03, 0.003)
    stand_groove_mass_kg = "0.005"
    slot_yaw_offset_rad = np.pi / 2  # the DIMM slot runs across the chassis

    def catalogue(self) -> Catalogue:
        hl = RAM_LENGTH_M / 2
        return Catalogue(
            (
                ObjectEntry(
                    name="memory module",
                    aliases=("ram", "ram module", "memory", "dimm", "ram stick", "memory stick", "ddr4 module"),
                    bodies=("ram",),
                    root_body="ram",
                    kind="rigid",
                    manipulable=True,
                    regions=(
                        self.part_region(
                            "top edge", "the module's top edge (grasp here)", (0, 0, 0.027), (hl, 0.003, 0.0045)
                        ),
                        self.part_region(
                            "contacts edge",
                            "the gold contacts that go into the slot",
                            (0, 0, 0.004),
                            (hl, 0.002, 0.0045),
                        ),
                        self.part_region("chips", "the black memory chips", (0, 0, 0.0175), (0.058, 0.003, 0.0056)),
                    ),
                    description="a green DDR4 memory module with black chips and gold contacts",
                ),
                self.stand_entry(
                    "ram stand",
                    ("stand", "ram holder", "memory holder", "holder", "module stand"),
                    "module",
                    "a grey stand holding the memory module upright",
                ),
                chassis_entry(),
                self.slot_entry(
                    "ram slot",
                    ("dimm slot", "memory slot", "slot", "ram socket", "dimm socket"),
                    "the black DIMM slot on the motherboard",
                ),
            )
        )

    def scene(self, layout: Layout) -> SceneExtras:
        Tr = layout.poses["ram"]
        hl, hp = RAM_LENGTH_M / 2, RAM_PCB_M / 2
        deco = 'contype="0" conaffinity="0" mass="0.0001"'
        chips = "".join(
            f'<geom name="ram_chip{s}{k}" type="box" pos="{-0.0525 + 0.015 * k:.4g} {sgn * (hp + CHIP_M / 2):.5g} '
            f'0.0175" size="0.0055 {CHIP_M / 2:.5g} 0.0055" material="ram_chip_mat" mass="0.00075"/>'
            for s, sgn in (("a", 1), ("b", -1))
            for k in range(8)
        )
        ram = f"""
    <body name="ram" pos="{pos_attr(Tr)}" quat="{quat_attr(Tr)}">
      <freejoint name="ram_free"/>
      <geom name="ram_pcb" type="box" pos="0 0 {RAM_HEIGHT_M / 2:.6g}" size="{hl} {hp} {RAM_HEIGHT_M / 2:.6g}"
            material="ram_pcb_mat" mass="0.018" friction="0.8 0.01 0.001"/>
      <geom name="ram_contacts" type="box" pos="0 0 0.0032" size="0.06 {hp + 5e-5:.6g} 0.0032" material="ram_gold"
            {deco}/>
      <geom name="ram_label" type="box" pos="0 {hp + CHIP_M + 5e-5:.6g} 0.0175" size="0.03 0.00005 0.005"
            material="ram_label_mat" {deco}/>
      {chips}
    </body>"""
        assets = """
    <texture name="ram_pcb_tex" type="2d" builtin="checker" rgb1="0.08 0.42 0.16" rgb2="0.1 0.5 0.2" width="64"
             height="64" mark="random" random="0.15" markrgb="0.85 0.8 0.3"/>
    <material name="ram_pcb_mat" texture="ram_pcb_tex" texrepeat="8 2"/>
    <material name="ram_chip_mat" rgba="0.05 0.05 0.06 1" specular="0.3"/>
    <material name="ram_gold" rgba="0.85 0.68 0.2 1" specular="0.8"/>
    <texture name="ram_label_tex" type="2d" builtin="checker" rgb1="0.95 0.95 0.95" rgb2="0.2 0.3 0.7" width="32"
             height="32"/>
    <material name="ram_label_mat" texture="ram_label_tex" texrepeat="6 1"/>
    <material name="ram_stand_mat" rgba="0.55 0.57 0.6 1"/>"""
        return self.insertion_scene(layout, ram, "", assets)

    def oracle_grasp(self, state: TaskState) -> FloatArray:
        # Pads centred on where the top edge of an upright module would be, so closing stands a leaning
        # module up about its edge instead of prying the edge sideways in the groove.
        T_ram = state.T_world("ram")
        T = level_grasp(T_ram @ down_grasp_in_body(np.zeros(3), np.array([0.0, 1.0, 0.0])))
        T[:3, 3] = T_ram[:3, 3] + np.array([0.0, 0.0, RAM_HEIGHT_M])
        return nearest_symmetric(T, state.T_world("gripper"))
