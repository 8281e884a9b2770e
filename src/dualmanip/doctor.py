"""`dualmanip doctor`: is this machine ready? Versions, both cameras, IK, and speed figures.

Every figure is measured now, on this machine; nothing is a threshold. Problems are listed in plain words
with what to do about them.
"""

from __future__ import annotations

import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dualmanip.sim.gl import configure_gl


@dataclass
class DoctorReport:
    versions: dict[str, str] = field(default_factory=dict)
    gl_backend: str = ""
    physics_steps_per_s: float = float("nan")
    realtime_factor: float = float("nan")
    render_ms: dict[str, float] = field(default_factory=dict)  # rgb + depth + segmentation, per camera
    ik_success_rate: float = float("nan")
    ik_ms_median: float = float("nan")
    ik_trials: int = 0
    contact_sheet: str = ""
    problems: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def _versions() -> dict[str, str]:
    import mujoco
    import scipy

    out = {
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
    }
    try:
        import torch

        out["torch"] = torch.__version__
    except ImportError:
        out["torch"] = "not installed"
    import dualmanip

    out["dualmanip"] = dualmanip.__version__
    return out


def run_doctor(
    out_dir: Path, *, ik_trials: int = 100, physics_steps: int = 2000, renders: int = 10, seed: int = 0
) -> DoctorReport:
    report = DoctorReport(gl_backend=configure_gl())
    report.versions = _versions()
    if report.versions.get("torch") == "not installed":
        report.problems.append("torch is not installed: run `make demo` (it installs torch==2.13.0 first).")

    from dualmanip.robot.kinematics import ArmKinematics
    from dualmanip.sim.simulation import Simulation

    sim = Simulation()
    # Physics speed: the robot holding its home posture (contacts, actuators, gravity compensation).
    t0 = time.perf_counter()
    import mujoco

    mujoco.mj_step(sim.model, sim.data, nstep=physics_steps)
    wall = time.perf_counter() - t0
    report.physics_steps_per_s = physics_steps / wall
    report.realtime_factor = physics_steps * sim.model.opt.timestep / wall

    # Cameras.
    try:
        from dualmanip.sim.cameras import CameraRig
        from dualmanip.viz.contact_sheet import save_contact_sheet

        with CameraRig(sim.model, width_px=sim.world.render_width_px, height_px=sim.world.render_height_px) as rig:
            frames = rig.render_all(sim.data)  # warm-up (shader compilation)
            for name in rig.cameras:
                t0 = time.perf_counter()
                for _ in range(renders):
                    rig.render(sim.data, name)
                report.render_ms[name] = 1e3 * (time.perf_counter() - t0) / renders
            for name, f in frames.items():
                if not np.any(f.depth_m > 0):
                    report.problems.append(f"camera {name!r} sees no depth: check its pose in the MJCF.")
        report.contact_sheet = str(save_contact_sheet(frames, out_dir / "doctor_cameras.png"))
    except Exception as exc:  # report, don't crash: the point of doctor is to say what is wrong
        report.problems.append(f"rendering failed: {exc}")

    # IK on random reachable poses (FK of random joint configurations).
    kin = ArmKinematics(sim.model)
    rng = np.random.default_rng(seed)
    ok, times = 0, []
    for _ in range(ik_trials):
        q = rng.uniform(kin.q_lower, kin.q_upper)
        T = kin.fk(q)
        t0 = time.perf_counter()
        res = kin.solve(T, rng=rng)
        times.append(time.perf_counter() - t0)
        ok += int(res.reachable)
    report.ik_trials = ik_trials
    report.ik_success_rate = ok / max(ik_trials, 1)
    report.ik_ms_median = 1e3 * float(np.median(times)) if times else float("nan")
    if report.ik_success_rate < 0.95:
        report.problems.append(f"IK solved only {100 * report.ik_success_rate:.0f}% of reachable poses.")
    return report
