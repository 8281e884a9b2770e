"""The `dualmanip` command line. Every user-caused error prints one line and exits non-zero."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from dualmanip.errors import DualManipError

app = typer.Typer(
    name="dualmanip",
    help="DualManip: dual-path semantic reasoning and geometric adaptation for dynamic manipulation.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
console = Console(stderr=False)
DEFAULT_OUT = Path("outputs")


def _print_doctor(report: object) -> None:
    from dualmanip.doctor import DoctorReport

    assert isinstance(report, DoctorReport)
    t = Table(title="dualmanip doctor", show_header=False)
    for k, v in report.versions.items():
        t.add_row(k, v)
    t.add_row("GL backend", report.gl_backend)
    t.add_row("physics", f"{report.physics_steps_per_s:,.0f} steps/s ({report.realtime_factor:.1f}x real time)")
    for cam, ms in report.render_ms.items():
        t.add_row(f"render {cam}", f"{ms:.1f} ms (RGB + depth + segmentation)")
    t.add_row(
        "IK",
        f"{100 * report.ik_success_rate:.1f}% of {report.ik_trials} reachable poses, "
        f"{report.ik_ms_median:.1f} ms median",
    )
    t.add_row("contact sheet", report.contact_sheet or "(not written)")
    console.print(t)
    if report.problems:
        for p in report.problems:
            console.print(f"[red]problem:[/red] {p}")
    else:
        console.print("[green]all checks passed[/green]")


@app.command()
def doctor(
    json_out: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
    out: Path = typer.Option(DEFAULT_OUT, help="Where to write the camera contact sheet."),
    ik_trials: int = typer.Option(100, min=1, help="Random reachable poses for the IK check."),
) -> None:
    """Check the installation: versions, both cameras (PNG contact sheet), IK, physics and render speed."""
    from dualmanip.doctor import run_doctor

    report = run_doctor(out, ik_trials=ik_trials)
    if json_out:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        _print_doctor(report)
    if report.problems:
        raise typer.Exit(1)


@app.command()
def reach(
    x: float = typer.Argument(..., help="TCP target x (m, world frame)."),
    y: float = typer.Argument(..., help="TCP target y (m)."),
    z: float = typer.Argument(..., help="TCP target z (m, table top = 0)."),
    yaw_deg: float = typer.Option(0.0, help="Rotation of the closing axis about world z (degrees)."),
    json_out: bool = typer.Option(False, "--json"),
) -> None:
    """Solve IK for a downward-pointing TCP pose and move the simulated arm there."""
    import numpy as np

    from dualmanip.errors import UnreachableError
    from dualmanip.robot.io import RobotCommand
    from dualmanip.robot.kinematics import ArmKinematics, Workspace
    from dualmanip.robot.motion import JointTrajectory
    from dualmanip.sim.robot_io import SimRobotIO
    from dualmanip.sim.simulation import Simulation

    a = np.deg2rad(yaw_deg)
    T = np.eye(4)
    y_axis, z_axis = np.array([-np.sin(a), np.cos(a), 0.0]), np.array([0.0, 0.0, -1.0])
    T[:3, :3] = np.stack([np.cross(y_axis, z_axis), y_axis, z_axis], axis=1)
    T[:3, 3] = [x, y, z]
    Workspace().check(T)
    sim = Simulation()
    io, kin = SimRobotIO(sim), ArmKinematics(sim.model)
    res = kin.solve(T, io.proprio().q_rad)
    if not res.reachable:
        raise UnreachableError(
            f"no joint configuration reaches {[x, y, z]} pointing down (best: {1e3 * res.position_error_m:.1f} mm, "
            f"{np.rad2deg(res.rotation_error_rad):.2f} deg off)."
        )
    traj = JointTrajectory.plan(io.proprio().q_rad, res.q_rad, kin.dq_limit)
    t0 = sim.time_s
    while sim.time_s - t0 < traj.duration_s + 0.5:
        io.apply(RobotCommand(traj.at(sim.time_s - t0), 0.14))
        sim.step_control()
    T_got = io.proprio().T_world_tcp
    result = {
        "q_rad": res.q_rad.round(5).tolist(),
        "ik_iterations": res.iterations,
        "move_duration_s": round(traj.duration_s, 3),
        "tracking_error_mm": round(1e3 * float(np.linalg.norm(T_got[:3, 3] - T[:3, 3])), 3),
    }
    if json_out:
        print(json.dumps(result))
    else:
        console.print(result)


@app.command()
def snapshot(
    camera: list[str] = typer.Option(["wrist", "fixed"], "--camera", "-c", help="Camera name(s) to render."),
    out: Path = typer.Option(DEFAULT_OUT / "snapshot.png", help="PNG contact sheet to write."),
    width: int = typer.Option(320, min=16, max=1920),
    height: int = typer.Option(240, min=16, max=1080),
) -> None:
    """Render the cell from the named cameras (RGB | depth | segmentation) to a PNG."""
    from dualmanip.sim.cameras import CameraRig
    from dualmanip.sim.gl import configure_gl
    from dualmanip.sim.simulation import Simulation
    from dualmanip.viz.contact_sheet import save_contact_sheet

    configure_gl()
    sim = Simulation()
    with CameraRig(sim.model, width_px=width, height_px=height) as rig:
        frames = {name: rig.render(sim.data, name) for name in camera}
    console.print(f"wrote {save_contact_sheet(frames, out)}")


@app.command()
def tasks(json_out: bool = typer.Option(False, "--json")) -> None:
    """List the registered tasks, their instructions and settings."""
    from dualmanip.sim.tasks.base import SETTINGS
    from dualmanip.sim.tasks.registry import all_task_names, get_task

    rows: list[dict[str, Any]] = []  # str fields, and lists of str for objects and settings
    for name in all_task_names():
        t = get_task(name)
        cat = t.catalogue()
        rows.append(
            {
                "task": name,
                "category": t.category,
                "instruction": t.instruction,
                "objects": list(cat.names),
                "settings": list(SETTINGS),
            }
        )
    if json_out:
        print(json.dumps(rows, indent=2))
        return
    table = Table(title="tasks (settings: " + ", ".join(SETTINGS) + ")")
    for col in ("task", "category", "instruction", "objects"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["task"], r["category"], r["instruction"], ", ".join(r["objects"]))
    console.print(table)


@app.command()
def view(
    task: str = typer.Option(..., "--task", "-t", help="Task name (see `dualmanip tasks`)."),
    setting: str = typer.Option("static", "--setting", "-s", help="static | single-change | continuous"),
    seed: int = typer.Option(0, "--seed"),
    out: Path | None = typer.Option(None, help="Video path (.mp4 or .gif); default outputs/view_TASK_SETTING_SEED.mp4"),
    fps: float = typer.Option(10.0, min=1.0, max=60.0, help="Camera rate and video frame rate."),
) -> None:
    """Render a video of the scene from both cameras while the privileged oracle solves it."""
    from dualmanip.runtime.clock import Rates
    from dualmanip.sim.env import EnvConfig, TaskEnv
    from dualmanip.sim.oracle import run_oracle
    from dualmanip.viz.video import VideoWriter, tile_frames

    env = TaskEnv(task, setting, EnvConfig(rates=Rates(camera_hz=fps), depth_noise=False))
    path = out or DEFAULT_OUT / f"view_{task}_{setting}_{seed}.mp4"
    video = VideoWriter(path, fps)
    last = [-1.0]

    def on_step(e: TaskEnv, phase: str) -> None:
        t = next(iter(e.frames.values())).time_s if e.frames else -1.0
        if t > last[0]:
            last[0] = t
            pert = "perturbing" if e.perturber.active else ""
            video.add(tile_frames(e.frames, f"{task} | {setting} | seed {seed} | t={t:5.2f}s | oracle {phase} {pert}"))

    with console.status(f"rendering {task} / {setting} / seed {seed} …"):
        result = run_oracle(env, seed, on_step=on_step)
    env.close()
    console.print(f"oracle: {'success' if result.success else 'failure'} ({result.reason}); wrote {video.close()}")


def _register_commands() -> None:
    from dualmanip.commands import bag, bench, checks, geometric, objects, runtime, semantic

    bag.register(app)
    bench.register(app)
    bench.register_compare(app)
    bench.register_change_report(app)
    checks.register(app)
    geometric.register(app)
    objects.register(app)
    runtime.register(app)
    runtime.register_config(app)
    semantic.register(app)


_register_commands()


def main() -> None:
    """Entry point: one line on stderr and a non-zero exit for every error, never a traceback.
    ``DUALMANIP_LOG=info`` shows the gate's per-update verdicts and other progress logs."""
    import logging

    level = os.environ.get("DUALMANIP_LOG", "WARNING").upper()
    logging.basicConfig(level=getattr(logging, level, logging.WARNING), format="%(name)s: %(message)s")
    try:
        app()  # usage errors are reported by typer itself (exit 2)
    except DualManipError as exc:
        print(f"dualmanip: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("dualmanip: interrupted", file=sys.stderr)
        sys.exit(130)
    except Exception as exc:
        if os.environ.get("DUALMANIP_DEBUG"):
            raise
        print(
            f"dualmanip: internal error: {type(exc).__name__}: {exc} (set DUALMANIP_DEBUG=1 for the traceback)",
            file=sys.stderr,
        )
        sys.exit(1)


if __name__ == "__main__":
    main()
