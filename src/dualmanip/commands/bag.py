"""`dualmanip record` (a simulated episode as a rosbag2), `dualmanip replay` (DualManip on a bag, commanding
nothing), `dualmanip live` (a real cell: a dry run, or execution through the gate) and `dualmanip
calibration` (the simulated cell's calibration file)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import typer
from rich.console import Console

from dualmanip.commands.runtime import CONFIG_HELP, LATENCY_HELP, OVERRIDES, PROFILE_HELP
from dualmanip.scene import Catalogue

if TYPE_CHECKING:
    from dualmanip.config import RunConfig
    from dualmanip.replay import ReplayFrame
    from dualmanip.runtime.cell import Cell
    from dualmanip.semantic.segmentation import Segmenter
    from dualmanip.types import Observation

console = Console(stderr=True)


def _catalogue(episode: dict[str, object], objects: list[str]) -> Catalogue:
    """The bag's recorded scene catalogue, or one from ``--object NAME[:KIND]`` (a real cell's): KIND is
    rigid (the default), articulated or deformable — it picks the geometric path's read-out — or fixture
    (not to be picked up)."""
    from dualmanip.errors import ConfigError
    from dualmanip.scene import ObjectEntry

    kinds: tuple[Literal["rigid", "articulated", "deformable", "fixture"], ...] = (
        "rigid",
        "articulated",
        "deformable",
        "fixture",
    )
    if objects:
        entries = []
        for spec in objects:
            name, _, kind = spec.partition(":")
            kind = kind.strip() or "rigid"
            if kind not in kinds:
                raise ConfigError(f"--object {spec!r}: the kind is one of {', '.join(kinds)}")
            entries.append(
                ObjectEntry(
                    name=name.strip().lower(),
                    aliases=(),
                    bodies=(),
                    root_body="",
                    kind=kinds[kinds.index(kind)],
                    manipulable=kind != "fixture",
                )
            )
        return Catalogue(tuple(entries))
    if "catalogue" in episode:
        return Catalogue.from_dict(episode["catalogue"])
    raise ConfigError("this bag names no objects: say which with --object NAME (repeatable)")


def register(app: typer.Typer) -> None:
    @app.command(context_settings=OVERRIDES)
    def record(
        ctx: typer.Context,
        task: str = typer.Option(..., "--task", "-t"),
        setting: str = typer.Option("static", "--setting", "-s"),
        seed: int = typer.Option(0, "--seed"),
        method: str = typer.Option("dualmanip", "--method", "-m", help="The method that drives the arm."),
        out: Path = typer.Option(Path("outputs/bags"), help="Folder the bag folder goes in."),
        latency: str = typer.Option("modelled", "--latency", help=LATENCY_HELP),
        latency_profile: Path | None = typer.Option(None, "--latency-profile", help=PROFILE_HELP),
        config_file: Path | None = typer.Option(None, "--config", help=CONFIG_HELP),
    ) -> None:
        """Run one simulated episode and write it as a rosbag2 (MCAP): colour, depth, camera info, joint
        states, tf, and the oracle's masks; the cell's calibration file goes in the bag folder."""
        from dualmanip.commands.runtime import latency_policy, run_config, run_one

        cfg = run_config(ctx, config_file)
        policy = latency_policy(latency, latency_profile)
        bag = out / f"{task}_{setting}_{seed}"
        result, _ = run_one(task, setting, method, seed, record=False, out=out, latency=policy, config=cfg, bag=bag)
        print(json.dumps({"bag": str(bag), "calibration": str(bag / "cell.yaml"), **result}, indent=2))

    @app.command(context_settings=OVERRIDES)
    def replay(
        ctx: typer.Context,
        bag: Path = typer.Argument(..., help="A rosbag2 folder or an .mcap file."),
        calibration: Path | None = typer.Option(None, help="The cell's calibration file (default: BAG/cell.yaml)."),
        objects: list[str] = typer.Option(
            [],
            "--object",
            help="An object in the scene, NAME[:rigid|articulated|deformable|fixture] (repeatable; default: the bag's).",
        ),
        instruction: str | None = typer.Option(None, help="What to do (default: the bag's recorded instruction)."),
        grasp_at: float | None = typer.Option(
            None, "--grasp-at", help="Plan on the first frames at or after this time (s)."
        ),
        seed: int = typer.Option(0, help="Seed of the grasp initialisation (default: the bag's)."),
        json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
        record_rrd: bool = typer.Option(False, "--record", help="Write a rerun recording of the replay."),
        out: Path = typer.Option(Path("outputs/replay"), help="Where the JSON and the recording go."),
        config_file: Path | None = typer.Option(None, "--config", help=CONFIG_HELP),
    ) -> None:
        """Run DualManip on a recorded bag, commanding nothing: the semantic path on the first frames, the
        geometric path and the feasibility check on every later one. Writes the transferred grasps and
        verdicts as JSON (and with --record a rerun recording)."""
        from dualmanip.bag.reader import BagSource
        from dualmanip.bag.recorded_masks import RecordedMasks
        from dualmanip.calibration import load_calibration
        from dualmanip.commands.runtime import run_config
        from dualmanip.errors import ConfigError

        cfg = run_config(ctx, config_file)
        cal_path = calibration or (bag / "cell.yaml" if bag.is_dir() else None)
        if cal_path is None or not cal_path.exists():
            raise ConfigError(f"no calibration file for {bag}: pass --calibration CELL.yaml")
        cal = load_calibration(cal_path)
        with BagSource(bag, cal) as src:
            ep = src.episode
            catalogue = _catalogue(ep, objects)
            text = instruction or str(ep.get("instruction", ""))
            if not text:
                raise ConfigError("this bag records no instruction: pass --instruction TEXT")
            segmenter: Segmenter
            if cfg.backends.segmenter == "oracle":
                segmenter = RecordedMasks(src.masks(), catalogue)  # the oracle's masks, recorded with the bag
            else:
                segmenter = cfg.backends.make_segmenter()
            seed = int(ep.get("seed", seed)) if seed == 0 else seed
            _judge(
                src.observations(),
                cameras=list(cal.cameras),
                catalogue=catalogue,
                instruction=text,
                segmenter=segmenter,
                cfg=cfg,
                seed=seed,
                grasp_at=grasp_at,
                out=out / f"{bag.stem}_replay",
                title=f"replay | {bag.name}",
                record_rrd=record_rrd,
                json_out=json_out,
                source={"bag": str(bag)},
            )

    @app.command(context_settings=OVERRIDES)
    def live(
        ctx: typer.Context,
        calibration: Path = typer.Option(..., help="The cell's calibration file (its cameras' serials too)."),
        robot: str = typer.Option(..., help="Your robot backend: MODULE:FACTORY, FACTORY(calibration) -> Robot."),
        objects: list[str] = typer.Option(
            [], "--object", help="An object in the scene, NAME[:rigid|articulated|deformable|fixture] (repeatable)."
        ),
        instruction: str = typer.Option(..., help="What to do."),
        execute: bool = typer.Option(
            False, "--execute", help="Move the arm (every command through the feasibility check and the gate)."
        ),
        duration_s: float = typer.Option(20.0, "--duration-s", help="Dry run: how long to watch (s)."),
        max_episode_s: float = typer.Option(60.0, "--max-episode-s", help="--execute: the episode's limit (s)."),
        seed: int = typer.Option(0, help="Seed of the grasp initialisation."),
        json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
        record_rrd: bool = typer.Option(False, "--record", help="Write a rerun recording."),
        out: Path = typer.Option(Path("outputs/live"), help="Where the JSON and the recording go."),
        config_file: Path | None = typer.Option(None, "--config", help=CONFIG_HELP),
    ) -> None:
        """DualManip on a real cell: RealSense cameras from the calibration file, your robot backend.
        Without --execute a dry run: the approved grasps are computed and shown on live frames, and nothing
        is commanded. With --execute the arm moves, every command having passed the feasibility check and
        the safety gate. See docs/real-robot.md."""
        from dualmanip.calibration import load_calibration
        from dualmanip.commands.runtime import run_config
        from dualmanip.errors import ConfigError
        from dualmanip.live import load_robot, realsense_cameras
        from dualmanip.runtime.cell import RealCell

        cfg = run_config(ctx, config_file)
        cal = load_calibration(calibration)
        cal.require_supported_robot()
        if not objects:
            raise ConfigError("name the scene's objects with --object NAME (repeatable)")
        catalogue = _catalogue({}, objects)
        segmenter = cfg.backends.make_segmenter()  # the oracle exists only in simulation: a one-line error
        bot = load_robot(robot, cal)
        cameras = realsense_cameras(cal, bot)
        cell = RealCell(
            bot,
            cameras,
            workspace_m=(cal.workspace_min_m, cal.workspace_max_m),
            name="live",
            instruction=instruction,
            catalogue=catalogue,
            segmenter=segmenter,
            max_episode_s=max_episode_s,
        )
        try:
            if not execute:
                _judge(
                    cell.watch(duration_s),
                    cameras=list(cal.cameras),
                    catalogue=catalogue,
                    instruction=instruction,
                    segmenter=segmenter,
                    cfg=cfg,
                    seed=seed,
                    grasp_at=None,
                    out=out / "live_dry_run",
                    title="live | dry run",
                    record_rrd=record_rrd,
                    json_out=json_out,
                    source={"calibration": str(calibration)},
                )
                return
            _execute(cell, cfg, seed, json_out)
        finally:
            for cam in cameras:
                getattr(cam, "close", lambda: None)()

    @app.command()
    def calibration(
        task: str = typer.Option("block-placement", "--task", "-t", help="Any task: the cell is the same."),
        out: Path = typer.Option(Path("outputs/cell.yaml")),
    ) -> None:
        """Write the simulated cell's calibration file (the format a real cell's file takes)."""
        from dualmanip.sim.calibration import sim_calibration
        from dualmanip.sim.env import TaskEnv

        env = TaskEnv(task, "static")
        env.reset(0)
        try:
            print(sim_calibration(env).save(out))
        finally:
            env.close()


def _judge(
    observations: Iterable[Observation],
    *,
    cameras: list[str],
    catalogue: Catalogue,
    instruction: str,
    segmenter: Segmenter,
    cfg: RunConfig,
    seed: int,
    grasp_at: float | None,
    out: Path,
    title: str,
    record_rrd: bool,
    json_out: bool,
    source: dict[str, str],
) -> None:
    """DualManip on ``observations``, commanding nothing: every frame's verdict to ``out``.json (and a rerun
    recording, ``out``.rrd, with ``record_rrd``); a summary line, or the JSON, printed."""
    import numpy as np

    from dualmanip.replay import replay as run_replay

    rec = None
    if record_rrd:
        from dualmanip.viz.recording import EpisodeRecorder

        rec = EpisodeRecorder(out.with_suffix(".rrd"), None, title=title)

    def on_frame(obs: Observation, f: ReplayFrame) -> None:
        if rec is None:
            return
        rec.frames(obs.time_s, obs.frames)
        T = f.T_world_approved or f.T_world_grasp
        if T is not None:
            c = None if f.contacts_world_m is None else np.asarray(f.contacts_world_m)
            rec.grasp(obs.time_s, np.asarray(T), c, f.approved, f.outcome)

    result = run_replay(
        observations,
        cameras=cameras,
        catalogue=catalogue,
        instruction=instruction,
        segmenter=segmenter,
        backends=cfg.backends,
        dualmanip=cfg.dualmanip,
        interaction=cfg.interaction,
        seed=seed,
        grasp_at_s=grasp_at,
        on_frame=on_frame,
    )
    files = rec.close() if rec is not None else []
    out.parent.mkdir(parents=True, exist_ok=True)
    path = out.with_suffix(".json")
    d = result.to_dict() | source | {"files": [str(f) for f in [path, *files]]}
    path.write_text(json.dumps(d, indent=1))
    if json_out:
        print(json.dumps(d, indent=1))
    else:
        print(
            f"planned at {result.planned_at_s:.2f} s: {'; '.join(result.plan)}\n"
            f"{d['approved_frames']} of {len(result.frames)} later frames gave an approved grasp; wrote {path}"
            + "".join(f", {f}" for f in files)
        )


def _execute(cell: Cell, cfg: RunConfig, seed: int, json_out: bool) -> None:
    """One episode of DualManip on a real cell; what it did, and how many commands the gate passed."""
    from dualmanip.methods.interaction import InteractionMethod
    from dualmanip.methods.registry import get_method
    from dualmanip.runtime.episode import run_episode
    from dualmanip.runtime.method import LatencyPolicy

    method = get_method("dualmanip", config=cfg)
    r = run_episode(cell, method, seed, latency=LatencyPolicy(mode="measured"), backends=cfg.backends, settle_s=0.0)
    assert isinstance(method, InteractionMethod)
    log = method.gate.log
    d = {
        "reason": r.reason,
        "sim_time_s": r.sim_time_s,
        "approved_grasps": sum(1 for g in log if g.approved),
        "refused_grasps": sum(1 for g in log if not g.approved),
        "notes": r.notes,
    }
    print(json.dumps(d, indent=1) if json_out else f"{r.reason}; the gate approved {d['approved_grasps']} grasps")
