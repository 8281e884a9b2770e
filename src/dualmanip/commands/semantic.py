"""`dualmanip plan`: the semantic path on a task's first observation — stages, grounded regions, constraints,
the solved pose — and an annotated image of it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.console import Console

console = Console()
DEFAULT_OUT = Path("outputs")


def _r(v: Any, nd: int = 4) -> Any:
    return np.round(np.asarray(v, float), nd).tolist()


def _report(preview: Any, task: str, seed: int, image_path: Path | None) -> dict[str, Any]:
    from scipy.spatial.transform import Rotation

    stages = []
    for sp in preview.stages:
        d: dict[str, Any] = {"stage": sp.stage.describe(), "action": sp.stage.action, "note": sp.note}
        d["grounded"] = [
            {
                "region": g.label,
                "point_world_m": _r(g.point_world_m),
                "direction_world": _r(g.direction_world, 3),
                "n_points": g.n_points,
                "cameras": g.camera_count,
            }
            for g in sp.groundings
        ]
        if sp.constraints is not None:
            d["constraints"] = {"source": sp.constraints.source, "relations": sp.constraints.describe()}
        if sp.solve is not None:
            s = sp.solve
            d["solved"] = {
                "object_position_world_m": _r(s.T_world_object[:3, 3]),
                "tcp_position_world_m": _r(s.T_world_tcp[:3, 3]),
                "tcp_rpy_deg": _r(Rotation.from_matrix(s.T_world_tcp[:3, :3]).as_euler("xyz", degrees=True), 2),
                "residuals_m": {k: float(f"{v:.2e}") for k, v in s.residuals.items()},
                "satisfied": s.satisfied,
                "reachable": s.reachable,
                "solve_time_ms": round(1000 * s.solve_time_s, 1),
            }
        stages.append(d)
    return {
        "task": task,
        "seed": seed,
        "instruction": preview.plan.instruction,
        "planner": preview.plan.planner,
        "stages": stages,
        "image": str(image_path) if image_path else None,
    }


def _print(report: dict[str, Any]) -> None:
    console.print(
        f"[bold]{report['task']}[/bold] seed {report['seed']}: {report['instruction']!r} ({report['planner']})"
    )
    for i, st in enumerate(report["stages"], 1):
        console.print(f"[bold]stage {i}[/bold]: {st['stage']}")
        for g in st["grounded"]:
            console.print(
                f"    grounded {g['region']}: p = {g['point_world_m']} m, v = {g['direction_world']} "
                f"({g['n_points']} points, {g['cameras']} camera(s))"
            )
        if "constraints" in st:
            console.print(f"    constraints ({st['constraints']['source']}):")
            for r in st["constraints"]["relations"]:
                console.print(f"      - {r}")
        if "solved" in st:
            s = st["solved"]
            ok = "[green]satisfied[/green]" if s["satisfied"] else "[red]not satisfied[/red]"
            reach = {True: "reachable", False: "[red]unreachable[/red]", None: "reachability not checked"}[
                s["reachable"]
            ]
            console.print(
                f"    solved: object at {s['object_position_world_m']} m, TCP at {s['tcp_position_world_m']} m "
                f"rpy {s['tcp_rpy_deg']} deg — {ok}, {reach}, {s['solve_time_ms']} ms"
            )
            for k, v in s["residuals_m"].items():
                console.print(f"      residual {k}: {v} m")
        if st["note"]:
            console.print(f"    note: {st['note']}")
    if report["image"]:
        console.print(f"wrote {report['image']}")


def register(app: typer.Typer) -> None:
    @app.command()
    def plan(
        task: str = typer.Option(..., "--task", "-t", help="Task name (see `dualmanip tasks`)."),
        seed: int = typer.Option(0, "--seed"),
        instruction: str | None = typer.Option(None, "--instruction", "-i", help="Default: the task's own."),
        planner: str = typer.Option("embedded", "--planner", help="embedded | vlm (task parsing and constraints)."),
        vlm_url: str = typer.Option("http://127.0.0.1:8000/v1", help="OpenAI-compatible base URL (--planner vlm)."),
        vlm_model: str = typer.Option("Qwen/Qwen3.5-2B", help="Model name the server serves (--planner vlm)."),
        out: Path = typer.Option(DEFAULT_OUT, help="Where to write plan_TASK_SEED.png."),
        json_out: bool = typer.Option(False, "--json", help="Print the report as JSON."),
    ) -> None:
        """Plan a task on its first observation: stages, grounded points, constraints and the solved pose."""
        from PIL import Image

        from dualmanip.errors import UnknownNameError
        from dualmanip.robot.kinematics import ArmKinematics
        from dualmanip.semantic.constraint_generation import EmbeddedConstraintGenerator, VLMConstraintGenerator
        from dualmanip.semantic.planner import get_planner
        from dualmanip.semantic.preview import preview_plan
        from dualmanip.sim.env import EnvConfig, TaskEnv
        from dualmanip.sim.oracle_segmenter import OracleSegmenter

        if planner not in ("embedded", "vlm"):
            raise UnknownNameError("planner", planner, ["embedded", "vlm"])
        env = TaskEnv(task, "static", EnvConfig())
        try:
            obs, _ = env.reset(seed)
            assert env.sim is not None and obs.proprio is not None
            catalogue = env.task.catalogue()
            if planner == "vlm":
                from dualmanip.semantic.vlm import VLMClient, VLMConfig

                cfg = VLMConfig(vlm_url, vlm_model)
                client = VLMClient(cfg)
                chosen = get_planner("vlm", config=cfg, client=client)
                generator: Any = VLMConstraintGenerator(client)
            else:
                chosen, generator = get_planner("embedded"), EmbeddedConstraintGenerator()
            preview = preview_plan(
                obs.frames,
                obs.proprio.q_rad,
                instruction or env.task.instruction,
                catalogue,
                segmenter=OracleSegmenter(env.sim.model, env.sim.data, catalogue),
                planner=chosen,
                generator=generator,
                kinematics=ArmKinematics(env.sim.model),
            )
        finally:
            env.close()
        path = None
        if preview.image is not None:
            out.mkdir(parents=True, exist_ok=True)
            path = out / f"plan_{task}_{seed}.png"
            Image.fromarray(preview.image).save(path)
        report = _report(preview, task, seed, path)
        if json_out:
            print(json.dumps(report, indent=2))
        else:
            _print(report)
