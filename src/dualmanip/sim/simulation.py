"""A MuJoCo model + data with the cell's robot wired up, stepped at the control rate.

This is the only place that touches ``MjData`` for stepping. The robot side reads and writes it through
:class:`dualmanip.sim.robot_io.SimRobotIO`; the cameras render from it; task scenes (later) add objects.
"""

from __future__ import annotations

import mujoco
import numpy as np

from dualmanip.runtime.clock import Rates
from dualmanip.sim.world import SceneExtras, WorldSpec, build_world_xml, home_qpos_prefix


class Simulation:
    """Owns ``model`` and ``data``; ``step_control()`` advances one control period of physics."""

    def __init__(
        self,
        extras: SceneExtras = SceneExtras(),
        *,
        world: WorldSpec = WorldSpec(),
        rates: Rates | None = None,
        model_name: str = "cell",
    ) -> None:
        self.world = world
        self.rates = rates if rates is not None else Rates(physics_dt_s=world.timestep_s)
        self.xml = build_world_xml(world, extras, model_name=model_name)
        self.model = mujoco.MjModel.from_xml_string(self.xml, dict(extras.files))
        self.model.opt.timestep = self.rates.physics_dt_s
        self.data = mujoco.MjData(self.model)
        self.reset()

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def reset(self, qpos: np.ndarray | None = None) -> None:
        """Reset to the keyframe-free default state, robot at home with the gripper open."""
        mujoco.mj_resetData(self.model, self.data)
        prefix = home_qpos_prefix()
        self.data.qpos[: prefix.size] = prefix
        self.data.ctrl[: prefix.size] = prefix
        if qpos is not None:
            self.data.qpos[:] = qpos
        mujoco.mj_forward(self.model, self.data)

    def step_control(self, n_periods: int = 1) -> None:
        """Advance ``n_periods`` control periods (``rates.physics_steps_per_control`` steps each)."""
        mujoco.mj_step(self.model, self.data, nstep=self.rates.physics_steps_per_control * n_periods)

    def state(self) -> np.ndarray:
        """Full physics state (for determinism checks and snapshots)."""
        size = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        out = np.empty(size)
        mujoco.mj_getState(self.model, self.data, out, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        return out

    def id(self, kind: str, name: str) -> int:
        """MuJoCo id of a named element; ``kind`` is 'body', 'geom', 'site', 'joint', 'actuator', …"""
        from dualmanip.errors import UnknownNameError

        obj = getattr(mujoco.mjtObj, f"mjOBJ_{kind.upper()}")
        i = mujoco.mj_name2id(self.model, obj, name)
        if i < 0:
            count = {
                "body": self.model.nbody,
                "geom": self.model.ngeom,
                "site": self.model.nsite,
                "joint": self.model.njnt,
                "actuator": self.model.nu,
            }.get(kind, 0)
            names = [mujoco.mj_id2name(self.model, obj, j) or "" for j in range(count)]
            raise UnknownNameError(kind, name, [n for n in names if n])
        return i
