"""`dualmanip run` (one episode of a method) and `dualmanip demo` (the main job on embedded defaults)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from dualmanip.runtime.method import LatencyPolicy

if TYPE_CHECKING:
    from dualmanip.config import RunConfig
    from dualmanip.runtime.cell import Cell
    from dualmanip.runtime.method import Method

console = Console()
DEFAULT_OUT = Path("outputs")


def latency_policy(mode: str, profile: Path | None) -> LatencyPolicy:
    """The ``--latency`` / ``--latency-profile`` options as a policy (the profile is checked now)."""
    from dualmanip.runtime.latency import check_mode

    policy = LatencyPolicy(mode=check_mode(mode), profile_path=str(profile) if profile else None)
    policy.model  # noqa: B018 (loads and validates the profile: a bad file is a one-line error here)
    return policy


OVERRIDES = {"allow_extra_args": True, "ignore_unknown_options": True}  # `--PATH VALUE` config overrides
CONFIG_HELP = (
    "YAML/JSON file of config overrides (then any `--PATH VALUE` after the options; see `dualmanip config`). "
    "The models: --planner embedded|vlm (with --vlm-url, --vlm-model, --vlm-api-key-env), --segmenter "
    "oracle|sam3 (with --sam3-path), --grasps antipodal|anygrasp (with --anygrasp-dir)."
)


def run_config(ctx: typer.Context, file: Path | None) -> RunConfig:
    """The run's settings: the defaults, the file's overrides, then the command line's (``ctx.args``, where
    the backend options are short for ``--backends.…``); every real backend chosen is built once now (a
    missing endpoint, key or weights: a one-line error)."""
    from dualmanip.config import RunConfig, resolve

    cfg = resolve(RunConfig, backend_aliases(ctx.args), file=file)
    cfg.backends.preflight()
    return cfg


# The backends' options, the same on run, bench, demo and replay (see dualmanip.backends).
BACKEND_OPTIONS = (
    "planner",
    "segmenter",
    "grasps",
    "vlm-url",
    "vlm-model",
    "vlm-api-key-env",
    "sam3-path",
    "anygrasp-dir",
)


def backend_aliases(args: Sequence[str]) -> list[str]:
    """``--planner vlm`` → ``--backends.planner vlm`` (and ``--planner=vlm``), for each backend option."""
    out = []
    for a in args:
        name, eq, value = a.partition("=")
        if name.startswith("--") and name[2:].replace("_", "-") in BACKEND_OPTIONS:
            a = f"--backends.{name[2:]}{eq}{value}"
        out.append(a)
    return out


LATENCY_HELP = "How local computation is charged: measured (wall time) | modelled (the latency profile)."
INTERACTION_HELP = "The interaction module's settings: shared (one for every method) | per-method (before unifying)."


def check_interaction(preset: str) -> str:
    from dualmanip.errors import UnknownNameError
    from dualmanip.methods.registry import INTERACTION_PRESETS

    if preset not in INTERACTION_PRESETS:
        raise UnknownNameError("interaction preset", preset, INTERACTION_PRESETS)
    return preset


PROFILE_HELP = "Latency profile for --latency modelled (default: the shipped 2-core CPU profile)."


def run_one(
    task: str,
    setting: str,
    method_name: str,
    seed: int,
    *,
    record: bool,
    out: Path,
    show_progress: bool = True,
    latency: LatencyPolicy | None = None,
    interaction: str = "shared",
    config: RunConfig | None = None,
    bag: Path | None = None,
) -> tuple[dict[str, object], list[Path]]:
    """One episode on the simulator; ``record``: a rerun recording and a video; ``bag``: write what the
    cell showed as a rosbag2 there (``dualmanip record``)."""
    from dualmanip.config import RunConfig
    from dualmanip.geometry import transform_points
    from dualmanip.methods.registry import get_method
    from dualmanip.runtime.episode import run_episode
    from dualmanip.sim.cell import SimCell
    from dualmanip.sim.env import TaskEnv
    from dualmanip.sim.tasks.registry import check_setting, get_task

    t = get_task(task)
    check_setting(setting)
    cfg = config or RunConfig()
    method = get_method(method_name, interaction=check_interaction(interaction), config=cfg)
    env = TaskEnv(t, setting, cfg.env)
    rec = None
    if record:
        from dualmanip.viz.recording import EpisodeRecorder

        stem = out / f"{method_name}_{task}_{setting}_{seed}"
        rec = EpisodeRecorder(
            stem.with_suffix(".rrd"),
            stem.with_suffix(".mp4"),
            fps=env.config.rates.camera_hz,
            title=f"{method_name} | {task} | {setting} | seed {seed}",
        )
    limit = t.max_episode_s
    cols = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:.1f}/{task.total:.0f} s sim"),
        TimeElapsedColumn(),
    )
    with Progress(*cols, console=console, disable=not show_progress, transient=True) as prog:
        bar = prog.add_task(f"{method_name} · {task} · {setting} · seed {seed}", total=limit + 1.5)
        seen = [0]
        norm_inv: dict[int, np.ndarray] = {}

        def on_tick(c: Cell, m: Method) -> None:
            e = cast(SimCell, c).env  # a SimCell, or the RecordingCell around one
            prog.update(bar, completed=min(e.sim.time_s, limit + 1.5) if e.sim else 0)
            if rec is None or e.sim is None:
                return
            t_now = e.sim.time_s
            rec.frames(t_now, e.frames, caption=f"{method_name}{' | perturbing' if e.perturber.active else ''}")
            ev = getattr(m, "events", [])
            for tt, text in ev[seen[0] :]:
                rec.event(tt, text)
            seen[0] = len(ev)
            v = getattr(m, "last_verdict", None)
            if v is not None and e.frames and abs(next(iter(e.frames.values())).time_s - t_now) < 1e-6:
                rec.grasp(t_now, v[0], v[1], v[2], v[3])
                path = getattr(m, "path", None)
                if path is not None and getattr(path, "last", None) is not None:
                    corr = path.last
                    # The template's normalised frame is fixed per object: invert its scale/centre once.
                    if id(path) not in norm_inv:
                        norm_inv[id(path)] = np.linalg.inv(path.T_tmpl_norm)
                    T = corr.T_world_norm @ norm_inv[id(path)]
                    rec.cloud(t_now, "object_cloud", corr.points_m)
                    rec.correspondences(
                        t_now, transform_points(T, path.template.points_m), corr.points_m, corr.A.argmax(axis=1)
                    )

        cell: Cell = SimCell(env, backends=cfg.backends)
        if bag is not None:
            from dualmanip.sim.bag_record import RecordingCell

            cell = RecordingCell(cast(SimCell, cell), bag)
        try:
            result = run_episode(
                cell, method, seed, latency=latency or LatencyPolicy(), backends=cfg.backends, on_tick=on_tick
            )
        finally:  # a bag or recording cut short is still closed and readable
            cell.close()
            files = rec.close() if rec is not None else []
    return result.to_dict(), files


def _summary(r: dict[str, object]) -> str:
    lat = r.get("adaptation_latency_median_ms")
    lat_s = f"{lat:.1f} ms median / {r.get('adaptation_latency_p95_ms'):.1f} ms p95" if lat is not None else "n/a"
    return (
        f"{'SUCCESS' if r['success'] else 'FAILURE'}: {r['reason']}\n"
        f"  method status: {r['method_status']}\n"
        f"  geometric updates: {r['geometric_updates']}, replans: {r['replans']}, rejected grasps: {r['rejected_grasps']}\n"
        f"  adaptation latency: {lat_s}\n"
        f"  simulated {r['sim_time_s']:.1f} s in {r['wall_time_s']:.1f} s wall; perturbation: {'; '.join(r['perturbation_events']) or 'none'}"  # type: ignore[arg-type]
    )


def register(app: typer.Typer) -> None:
    @app.command(context_settings=OVERRIDES)
    def run(
        ctx: typer.Context,
        task: str = typer.Option(..., "--task", "-t"),
        setting: str = typer.Option("static", "--setting", "-s"),
        method: str = typer.Option("dualmanip", "--method", "-m"),
        seed: int = typer.Option(0, "--seed"),
        record: bool = typer.Option(False, "--record", help="Write a rerun .rrd and an MP4 of the episode."),
        out: Path = typer.Option(DEFAULT_OUT),
        json_out: bool = typer.Option(False, "--json"),
        latency: str = typer.Option("measured", "--latency", help=LATENCY_HELP),
        latency_profile: Path | None = typer.Option(None, "--latency-profile", help=PROFILE_HELP),
        interaction: str = typer.Option("shared", "--interaction", help=INTERACTION_HELP),
        config_file: Path | None = typer.Option(None, "--config", help=CONFIG_HELP),
    ) -> None:
        """Run one episode and print success, reason, geometric updates, replans and adaptation latency."""
        cfg = run_config(ctx, config_file)
        policy = latency_policy(latency, latency_profile)
        result, files = run_one(
            task,
            setting,
            method,
            seed,
            record=record,
            out=out,
            show_progress=not json_out,
            latency=policy,
            interaction=interaction,
            config=cfg,
        )
        if json_out:
            print(json.dumps({**result, "files": [str(f) for f in files]}, indent=2))
        else:
            console.print(_summary(result))
            for f in files:
                console.print(f"  wrote {f}")
        if not result["success"]:
            raise typer.Exit(1)

    @app.command(context_settings=OVERRIDES)
    def demo(
        ctx: typer.Context,
        out: Path = typer.Option(DEFAULT_OUT),
        seed: int = typer.Option(0),
        latency: str = typer.Option("measured", "--latency", help=LATENCY_HELP),
        latency_profile: Path | None = typer.Option(None, "--latency-profile", help=PROFILE_HELP),
        config_file: Path | None = typer.Option(None, "--config", help=CONFIG_HELP),
    ) -> None:
        """DualManip on snake-placement under continuous change (embedded defaults), recorded."""
        cfg = run_config(ctx, config_file)
        policy = latency_policy(latency, latency_profile)
        result, files = run_one(
            "snake-placement", "continuous", "dualmanip", seed, record=True, out=out, latency=policy, config=cfg
        )
        console.print(_summary(result))
        for f in files:
            console.print(f"  wrote {f}")
        rrd = [f for f in files if f.suffix == ".rrd"]
        if rrd:
            console.print(f"Open the recording with: .venv/bin/rerun {rrd[0]}   (the video plays anywhere)")


def register_config(app: typer.Typer) -> None:
    @app.command(context_settings=OVERRIDES)
    def config(
        ctx: typer.Context,
        config_file: Path | None = typer.Option(None, "--config", help=CONFIG_HELP),
        tracker: bool = typer.Option(False, "--tracker", help="The geometric path's config (corr-eval, latency)."),
    ) -> None:
        """Print the resolved configuration (defaults, then a file's and the command line's overrides) as JSON
        with its digest. Any field is an override: `--dualmanip.tracker.readout.name rigid`."""
        from dualmanip.config import RunConfig, TrackerConfig, digest, resolve, to_dict

        kind = TrackerConfig if tracker else RunConfig
        cfg = resolve(kind, list(ctx.args), file=config_file)
        print(json.dumps({"digest": digest(cfg), "config": to_dict(cfg)}, indent=2))
