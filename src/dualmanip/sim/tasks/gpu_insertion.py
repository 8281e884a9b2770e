"""gpu-insertion — "insert the graphics card into the PCIe slot".

Task description
    A compact graphics card (170 x 104 mm green PCB, 1.6 mm, with a 35 mm dark cooler shroud and two fans
    on one side, a steel rear bracket and an 85 mm x16 edge connector; 0.4 kg) stands upright in a card
    stand beside an open PC chassis. The robot grasps it from above across its thickness (37 mm, well
    inside the 140 mm stroke) near its top edge, carries it over the chassis and lowers it into the
    motherboard's PCIe x16 slot (groove 8 mm deep, 2.0 mm total clearance across, 3 mm along, 1 mm lead-in
    chamfers) while its bracket slides down the rear bracket window (1.5 mm clear each side), which holds
    the card upright as the rear panel does in a real case.
    Why upright in a stand: lying flat, the card's length (170 mm) exceeds the stroke and its thickness is
    too low to pinch above the table, and a parallel gripper cannot turn it 90 degrees in hand; standing
    in a stand it is grasped top-down and needs only a yaw turn to line up with the slot.
Randomisations
    Chassis position (+-5 cm) and heading (+-15 deg); stand position (clear of the chassis, in reach) and
    heading (parallel to the slot +-30 deg, bracket towards the chassis' rear). Single-change: the stand
    (with the card in it) is slid 5-20 cm and turned up to 90 deg once the gripper comes near.
    Continuous: the stand keeps sliding and turning until the card is grasped.
Success conditions
    The card's edge connector is in the slot (within the slot's clearance across and along), at least
    70 % of the slot depth deep at its shallower end, tilted less than 5 deg from the slot's axis (the
    card fits only one way round), at rest, and out of the gripper.
"""

from __future__ import annotations

import numpy as np

from dualmanip.scene import Catalogue, ObjectEntry
from dualmanip.sim.tasks.base import Layout, TaskState
from dualmanip.sim.tasks.common import down_grasp_in_body, level_grasp, nearest_symmetric, pos_attr, quat_attr
from dualmanip.sim.tasks.insertion import InsertionTask
from dualmanip.sim.tasks.pc_chassis import (
    GPU_BRACKET_X_M,
    GPU_BRACKET_Y_M,
    GPU_PCB_M,
    GPU_TAB_LENGTH_M,
    PCIE_SLOT,
    PCIE_SLOT_BODY,
    Insertion,
    SlotSpec,
    WallStyle,
    chassis_entry,
)
from dualmanip.sim.tasks.registry import register_task
from dualmanip.sim.world import SceneExtras
from dualmanip.types import FloatArray

# Card frame: origin at the middle of the edge connector's bottom line, x along the card towards the
# bracket, y across (cooler on -y), z up. Extents in that frame (m).
TAB_H_M = 0.010
PCB_X_M = (GPU_BRACKET_X_M - 0.0006 - 0.170, GPU_BRACKET_X_M - 0.0006)
PCB_Z_M = (TAB_H_M, 0.104)
SHROUD_X_M = (PCB_X_M[0] + 0.005, PCB_X_M[1] - 0.005)
SHROUD_Y_M = (-GPU_PCB_M / 2 - 0.035, -GPU_PCB_M / 2)
SHROUD_Z_M = (0.016, 0.102)
BRACKET_Z_M = (0.012, 0.112)
# Grasp: TCP 12 mm below the top edge, over the centre of mass along the card, midway across it.
GRASP_IN_CARD_M = np.array([-0.015, (SHROUD_Y_M[0] + GPU_PCB_M / 2) / 2, PCB_Z_M[1] - 0.012])
STAND_SLOT = SlotSpec(GPU_TAB_LENGTH_M + 0.005, GPU_PCB_M + 0.003, 0.008, 0.020)
INSERTION = Insertion(
    "graphics card", "gpu", PCIE_SLOT_BODY, "PCIe slot", PCIE_SLOT, GPU_TAB_LENGTH_M, GPU_PCB_M, False
)


def _mid_half(lo_hi: tuple[float, float]) -> tuple[float, float]:
    return (lo_hi[0] + lo_hi[1]) / 2, (lo_hi[1] - lo_hi[0]) / 2


@register_task
class GpuInsertion(InsertionTask):
    name = "gpu-insertion"
    instruction = "insert the graphics card into the PCIe slot"
    active_object = "graphics card"
    insertion = INSERTION
    part_body = "gpu"
    stand_slot = STAND_SLOT
    stand_foot_half_m = (0.10, 0.035, 0.003)
    stand_groove_mass_kg = "0.01"

    def catalogue(self) -> Catalogue:
        (px, hx), (sy, hy) = _mid_half(PCB_X_M), _mid_half(SHROUD_Y_M)
        tab = (GPU_TAB_LENGTH_M / 2, 0.002, TAB_H_M / 2 + 0.001)
        return Catalogue(
            (
                ObjectEntry(
                    name="graphics card",
                    aliases=("gpu", "video card", "graphics board", "card", "gpu card", "display card"),
                    bodies=("gpu",),
                    root_body="gpu",
                    kind="rigid",
                    manipulable=True,
                    regions=(
                        self.part_region(
                            "top edge", "the card's top edge (grasp here)", (px, sy, 0.094), (hx, hy + 0.003, 0.011)
                        ),
                        self.part_region(
                            "bracket",
                            "the steel rear bracket",
                            (GPU_BRACKET_X_M, -0.0178, 0.062),
                            (0.002, 0.021, 0.051),
                        ),
                        self.part_region("contacts edge", "the PCIe edge connector", (0, 0, TAB_H_M / 2), tab),
                        self.part_region(
                            "cooler shroud",
                            "the cooler shroud and its fans",
                            (px, sy - 0.001, 0.059),
                            (hx, hy + 0.002, 0.044),
                        ),
                    ),
                    description="a compact graphics card with a dark two-fan cooler and a steel bracket",
                ),
                self.stand_entry(
                    "card stand",
                    ("stand", "gpu stand", "holder", "card holder", "gpu holder"),
                    "card",
                    "a grey stand holding the graphics card upright",
                ),
                chassis_entry(),
                self.slot_entry(
                    "pcie slot",
                    ("pci express slot", "pcie x16 slot", "x16 slot", "graphics slot", "slot", "pci-e slot"),
                    "the black PCIe x16 slot on the motherboard",
                ),
            )
        )

    def scene(self, layout: Layout) -> SceneExtras:
        Tg = layout.poses["gpu"]
        (px, hx), (pz, hz) = _mid_half(PCB_X_M), _mid_half(PCB_Z_M)
        (sx, shx), (sy, shy), (sz, shz) = _mid_half(SHROUD_X_M), _mid_half(SHROUD_Y_M), _mid_half(SHROUD_Z_M)
        (by, bhy), (bz, bhz) = _mid_half(GPU_BRACKET_Y_M), _mid_half(BRACKET_Z_M)
        hp = GPU_PCB_M / 2
        deco = 'contype="0" conaffinity="0" mass="0.0001"'
        fans = "".join(
            f'<geom name="gpu_fan{i}" type="cylinder" pos="{sx + dx:.4g} {SHROUD_Y_M[0] - 3e-4:.5g} {sz:.4g}" '
            f'euler="1.5708 0 0" size="0.037 0.0003" material="gpu_fan_mat" {deco}/>'
            f'<geom name="gpu_hub{i}" type="cylinder" pos="{sx + dx:.4g} {SHROUD_Y_M[0] - 7e-4:.5g} {sz:.4g}" '
            f'euler="1.5708 0 0" size="0.013 0.0003" material="gpu_hub_mat" {deco}/>'
            for i, dx in enumerate((-0.04, 0.04))
        )
        card = f"""
    <body name="gpu" pos="{pos_attr(Tg)}" quat="{quat_attr(Tg)}">
      <freejoint name="gpu_free"/>
      <geom name="gpu_tab" type="box" pos="0 0 {TAB_H_M / 2}" size="{GPU_TAB_LENGTH_M / 2} {hp} {TAB_H_M / 2}"
            material="gpu_pcb_mat" mass="0.005"/>
      <geom name="gpu_contacts" type="box" pos="0 0 0.004" size="{GPU_TAB_LENGTH_M / 2 - 0.002} {hp + 5e-5:.6g} 0.0035"
            material="gpu_gold" {deco}/>
      <geom name="gpu_pcb" type="box" pos="{px:.6g} 0 {pz:.6g}" size="{hx:.6g} {hp} {hz:.6g}" material="gpu_pcb_mat"
            mass="0.09"/>
      <geom name="gpu_shroud" type="box" pos="{sx:.6g} {sy:.6g} {sz:.6g}" size="{shx:.6g} {shy:.6g} {shz:.6g}"
            material="gpu_shroud_mat" mass="0.27"/>
      <geom name="gpu_bracket" type="box" pos="{GPU_BRACKET_X_M} {by:.6g} {bz:.6g}" size="0.0006 {bhy:.6g} {bhz:.6g}"
            material="gpu_bracket_mat" mass="0.035"/>
      {fans}
    </body>"""
        foot = self.stand_foot_half_m
        top = STAND_SLOT.housing_m
        # Smooth plastic, and its friction wins: an off-centre grip slides the card out, not the stand up.
        smooth = 'material="gpu_stand_mat" mass="0.01" priority="1" friction="0.3 0.005 0.0001"'
        sup = WallStyle(smooth, 0.004, 0.002, (0, 0, top))
        supports = "".join(  # uprights either side of the card, clear of the pads, keep it standing
            sup.wall(f"gpu_stand_sup{i}{k}", 0, x, 0.006, face, sgn, (foot[2] * 2 - top, 0.045))
            for i, x in enumerate((-0.085, 0.04))
            for k, (face, sgn) in enumerate(((hp + 0.0015, 1), (SHROUD_Y_M[0] - 0.0015, -1)))
        )
        assets = """
    <texture name="gpu_pcb_tex" type="2d" builtin="checker" rgb1="0.06 0.35 0.14" rgb2="0.08 0.42 0.17" width="64"
             height="64" mark="random" random="0.12" markrgb="0.85 0.8 0.35"/>
    <material name="gpu_pcb_mat" texture="gpu_pcb_tex" texrepeat="6 4"/>
    <texture name="gpu_shroud_tex" type="2d" builtin="gradient" rgb1="0.25 0.26 0.3" rgb2="0.1 0.1 0.12" width="64"
             height="64" mark="random" random="0.05" markrgb="0.8 0.2 0.15"/>
    <material name="gpu_shroud_mat" texture="gpu_shroud_tex" texrepeat="3 2"/>
    <texture name="gpu_fan_tex" type="2d" builtin="checker" rgb1="0.05 0.05 0.05" rgb2="0.3 0.3 0.32" width="32"
             height="32"/>
    <material name="gpu_fan_mat" texture="gpu_fan_tex" texrepeat="4 4"/>
    <material name="gpu_hub_mat" rgba="0.8 0.15 0.12 1"/>
    <material name="gpu_gold" rgba="0.85 0.68 0.2 1" specular="0.8"/>
    <material name="gpu_bracket_mat" rgba="0.75 0.76 0.78 1" specular="0.6"/>
    <material name="gpu_stand_mat" rgba="0.55 0.57 0.6 1"/>"""
        return self.insertion_scene(layout, card, "\n      " + supports, assets)

    def oracle_grasp(self, state: TaskState) -> FloatArray:
        # Level, at the grasp point of an upright card standing on the same edge: closing stands a
        # leaning card up about its edge. Both closing directions are equivalent; take the nearer one.
        T_gpu = state.T_world("gpu")
        T = level_grasp(T_gpu @ down_grasp_in_body(GRASP_IN_CARD_M, np.array([0.0, 1.0, 0.0])))
        yaw = T_gpu[:3, 0].copy()
        yaw[2] = 0.0
        yaw /= np.linalg.norm(yaw)
        T[:3, 3] = T_gpu[:3, 3] + yaw * GRASP_IN_CARD_M[0] + T[:3, 1] * GRASP_IN_CARD_M[1] + [0, 0, GRASP_IN_CARD_M[2]]
        return nearest_symmetric(T, state.T_world("gripper"))
