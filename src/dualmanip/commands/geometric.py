"""`dualmanip train | corr-eval | latency`: the geometric path's training and benchmarks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from dualmanip.commands.runtime import CONFIG_HELP, LATENCY_HELP, OVERRIDES, PROFILE_HELP

if TYPE_CHECKING:
    from dualmanip.geometric.tracker import TrackerConfig

console = Console()


CACHE_HELP = "Keep each seed's rendered sequence in this folder and reuse it (keyed by the simulator's code)."


def tracker_config(ctx: typer.Context, file: Path | None) -> TrackerConfig:
    """The geometric path's config: defaults, then a file's and the command line's overrides."""
    from dualmanip.config import TrackerConfig, resolve

    return resolve(TrackerConfig, list(ctx.args), file=file)


def _task_for_object(name: str) -> str:
    """Accept a task name or an object name/alias; return the task whose active object it is."""
    from dualmanip.errors import UnknownNameError
    from dualmanip.sim.tasks.registry import all_task_names, get_task

    key = name.strip().lower()
    known = []
    for t in all_task_names():
        task = get_task(t)
        entry = task.catalogue().get(task.active_object)
        names = {t, entry.name, entry.name.replace(" ", "_"), *entry.aliases}
        known += [entry.name.replace(" ", "_"), t]
        if key in names or key.replace("_", " ") in names:
            return t
    raise UnknownNameError("object", name, known)


def register(app: typer.Typer) -> None:
    @app.command()
    def train(
        object: str | None = typer.Option(
            None, "--object", "-o", help="Object (e.g. block_fish) or its task (block-placement)."
        ),
        category: str | None = typer.Option(
            None, "--category", help="Train one network for the objects of --objects, saved as this category."
        ),
        objects: str | None = typer.Option(None, "--objects", help="With --category: the instances, comma list."),
        steps: int = typer.Option(1500, min=1),
        frames: int = typer.Option(100, min=4, help="Rendered observations per camera (the paper: 100)."),
        seed: int = typer.Option(0),
        out: Path | None = typer.Option(
            None, help="Checkpoint path (default: the user directory's; a shipped one is never overwritten)."
        ),
        data_root: Path | None = typer.Option(
            None, help="Where the rendered dataset is cached (default: outputs/data; a user object's folder)."
        ),
        normals: bool = typer.Option(
            False, "--normals", help="Oriented surface normals as input beside the coordinates (NetConfig.normals)."
        ),
    ) -> None:
        """Train (or resume) the correspondence network for one object; writes an atomic checkpoint."""
        from dualmanip.errors import ConfigError
        from dualmanip.geometric.network import NetConfig
        from dualmanip.geometric.training.dataset import DatasetConfig, object_of_task
        from dualmanip.geometric.training.train import TrainConfig
        from dualmanip.geometric.training.train import train as run_train
        from dualmanip.objects import store

        if (object is None) == (category is None) or (category is None) != (objects is None):
            raise ConfigError("train needs --object NAME, or --category NAME with --objects A,B,…")
        names = [object] if object is not None else [o.strip() for o in (objects or "").split(",") if o.strip()]
        tasks = [_task_for_object(n) for n in names]
        objs = [object_of_task(t) for t in tasks]
        obj = category or objs[0]
        path = out or store.checkpoint_path(f"category_{category}" if category else obj)
        roots = [data_root or store.data_root(store.user_object(o)) for o in objs]
        cfg = TrainConfig(
            steps=steps, seed=seed, dataset=DatasetConfig(frames=frames, seed=seed), net=NetConfig(normals=normals)
        )
        cols = (
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"),
        )
        with Progress(*cols, console=console) as prog:
            data_bar = prog.add_task("render data", total=frames * len(tasks), info="")
            bar = prog.add_task(f"train {obj}", total=steps, info="")
            ck = run_train(
                tasks[0] if category is None else tasks,
                path,
                cfg,
                data_root=roots[0] if category is None else roots,
                category=category,
                on_data=lambda i, n: prog.update(data_bar, completed=i),
                on_step=lambda s, m: prog.update(
                    bar, completed=s, info=f"loss {m['loss']:.2f}  canon err {m['canon_err_mm']:.1f} mm"
                ),
            )
            prog.update(data_bar, completed=frames * len(tasks))
        console.print(
            f"wrote {path} (step {ck.step}; canonical error {ck.metrics.get('canon_err_mm', float('nan')):.1f} mm on the last batch)"
        )
        if category is None and not store.is_user_object(obj) and out is None:
            console.print(f"a built-in object runs on its shipped network; pass --checkpoint {path} to use this one")

    @app.command("corr-eval", context_settings=OVERRIDES)
    def corr_eval(
        ctx: typer.Context,
        object: str = typer.Option(..., "--object", "-o"),
        setting: str = typer.Option("single-change", "--setting", "-s"),
        seeds: int = typer.Option(5, min=1, help="Episodes: seeds seed-offset … seed-offset+N-1."),
        seed_offset: int = typer.Option(
            1000, "--seed-offset", help="First seed (default 1000: the development range; report on others)."
        ),
        checkpoint: Path | None = typer.Option(None),
        no_baselines: bool = typer.Option(False, "--no-baselines", help="Skip ICP and CPD."),
        sinkhorn: str = typer.Option("dustbin", help="dustbin (default) | balanced: the measured comparison."),
        transfer: list[str] = typer.Option(
            [],
            "--transfer",
            help="Also score these contact read-outs on the same frames: rigid | part-rigid | deform | affinity | canonical.",
        ),
        json_out: bool = typer.Option(False, "--json"),
        config_file: Path | None = typer.Option(None, "--config", help=CONFIG_HELP),
        cache: Path | None = typer.Option(None, "--cache", help=CACHE_HELP),
    ) -> None:
        """Contact-transfer error vs exact ground truth: the network, rigid ICP and non-rigid CPD. The geometric
        path's config can be overridden after the options (`--correspondence.iterations 15`, see
        `dualmanip config --tracker`)."""
        from dualmanip.geometric.checkpoint import default_path, load_checkpoint
        from dualmanip.geometric.evaluation.evaluate import evaluate
        from dualmanip.geometric.training.dataset import object_of_task
        from dualmanip.sim.tasks.registry import check_setting

        task = _task_for_object(object)
        check_setting(setting)
        obj = object_of_task(task)
        ck = load_checkpoint(checkpoint or default_path(obj), expect_object=obj)
        with console.status(f"evaluating {obj} / {setting} …"):
            from dualmanip.errors import UnknownNameError

            if sinkhorn not in ("dustbin", "balanced"):
                raise UnknownNameError("sinkhorn form", sinkhorn, ("dustbin", "balanced"))
            from dualmanip.geometric.evaluation.references import REFERENCES

            readouts = ("rigid", "part-rigid", "deform", *REFERENCES)
            for name in transfer:
                if name not in readouts:
                    raise UnknownNameError("contact read-out", name, readouts)
            report = evaluate(
                ck,
                task,
                setting,
                range(seed_offset, seed_offset + seeds),
                baselines=not no_baselines,
                sinkhorn=sinkhorn,
                transfers=tuple(transfer),
                tracker=tracker_config(ctx, config_file),
                cache=cache,
            )
        if json_out:
            print(json.dumps(report, indent=2))
        else:
            console.print(report)

    @app.command(context_settings=OVERRIDES)
    def frames(
        ctx: typer.Context,
        object: str = typer.Option("soft_snake", "--object", "-o"),
        setting: str = typer.Option("continuous", "--setting", "-s"),
        seeds: int = typer.Option(3, min=1, help="Sequences: seeds seed-offset … seed-offset+N-1."),
        seed_offset: int = typer.Option(2000, "--seed-offset", help="First seed (default: latency's range)."),
        cache: Path | None = typer.Option(Path("outputs/cache/sequences"), "--cache", help=CACHE_HELP),
        save_contacts: Path | None = typer.Option(
            None, "--save-contacts", help="Write every frame's two contacts (.npy) to compare revisions."
        ),
        profile: bool = typer.Option(False, "--profile", help="Print a cProfile of the timed pass instead."),
        checkpoint: Path | None = typer.Option(None),
        config_file: Path | None = typer.Option(None, "--config", help=CONFIG_HELP),
        json_out: bool = typer.Option(False, "--json"),
    ) -> None:
        """Recorded frames through the geometric path: update time as a ratio to the machine's reference
        workload, per stage, or a profile; the contacts of every frame for an equivalence check."""
        from dualmanip.bench import frames as fr
        from dualmanip.geometric.checkpoint import default_path, load_checkpoint
        from dualmanip.geometric.evaluation.sequences import make_sequences
        from dualmanip.geometric.training.dataset import object_of_task
        from dualmanip.sim.tasks.registry import check_setting

        task_name = _task_for_object(object)
        check_setting(setting)
        obj = object_of_task(task_name)
        ck = load_checkpoint(checkpoint or default_path(obj), expect_object=obj)
        cfg = tracker_config(ctx, config_file)
        with console.status(f"recording {obj} / {setting} …"):
            seqs = [
                q
                for q in make_sequences(task_name, setting, range(seed_offset, seed_offset + seeds), cache=cache)
                if q.targets
            ]
        if not seqs:
            from dualmanip.errors import InvalidInputError

            raise InvalidInputError(
                f"no {obj} {setting} seed in {seed_offset}..{seed_offset + seeds - 1} has frames to replay"
            )
        if profile:
            print(fr.profile(ck, seqs, cfg))
            return
        result = fr.replay(ck, seqs, cfg)
        summary = {"object": obj, "setting": setting, "seeds": [q.seed for q in seqs], **result.summary()}
        if save_contacts is not None:
            summary["contacts"] = str(fr.save_contacts(result, save_contacts))
        if json_out:
            print(json.dumps(summary, indent=2))
        else:
            console.print(summary)

    @app.command(context_settings=OVERRIDES)
    def latency(
        ctx: typer.Context,
        object: str = typer.Option("soft_snake", "--object", "-o"),
        setting: str | None = typer.Option(
            None, "--setting", "-s", help="Default: continuous (per stage), single-change (with --methods)."
        ),
        updates: int = typer.Option(20, min=1, help="Timed updates (the paper averages 20)."),
        threads: int = typer.Option(2, min=1),
        checkpoint: Path | None = typer.Option(None),
        methods: str | None = typer.Option(
            None,
            "--methods",
            help="Time these methods side by side in one episode each (comma list, or 'all'): ratios to DualManip.",
        ),
        task: list[str] = typer.Option(
            [], "--task", "-t", help="With --methods: the episodes' tasks (repeatable; default block-placement)."
        ),
        seed_offset: int | None = typer.Option(
            None, "--seed-offset", help="First seed (default: 0 with --methods, 2000 per stage)."
        ),
        episodes: int = typer.Option(1, min=1, help="With --methods: episodes per method and task."),
        latency: str = typer.Option("measured", "--latency", help=LATENCY_HELP),
        latency_profile: Path | None = typer.Option(None, "--latency-profile", help=PROFILE_HELP),
        save_profile: Path | None = typer.Option(
            None,
            "--save-profile",
            help="With --methods: write the latency profile of the work done (default tasks: all six).",
        ),
        json_out: bool = typer.Option(False, "--json"),
        config_file: Path | None = typer.Option(None, "--config", help=CONFIG_HELP),
        cache: Path | None = typer.Option(None, "--cache", help=CACHE_HELP),
    ) -> None:
        """Adaptation latency: the geometric path per stage (default), or every method side by side (--methods)."""
        from dualmanip.geometric.checkpoint import default_path, load_checkpoint
        from dualmanip.geometric.evaluation.latency import measure
        from dualmanip.geometric.training.dataset import object_of_task

        if methods is not None:
            from dualmanip.bench.grid import PAPER_ORDER
            from dualmanip.bench.latency import PROFILE_METHODS, SIDE_BY_SIDE, profile_from, render, side_by_side
            from dualmanip.bench.store import git_revision
            from dualmanip.commands.runtime import latency_policy, run_config
            from dualmanip.errors import ConfigError, UnknownNameError
            from dualmanip.methods.registry import METHODS
            from dualmanip.sim.tasks.registry import check_setting, get_task

            default = PROFILE_METHODS if save_profile else SIDE_BY_SIDE
            names = default if methods == "all" else tuple(m.strip() for m in methods.split(",") if m.strip())
            for m in names:
                if m not in METHODS:
                    raise UnknownNameError("method", m, METHODS)
            tasks = task or (list(PAPER_ORDER) if save_profile else ["block-placement"])
            for t in tasks:
                get_task(t)
            sett = check_setting(setting) if setting else (None if save_profile else "single-change")
            policy = latency_policy(latency, latency_profile)
            if save_profile and policy.mode != "measured":
                raise ConfigError("--save-profile measures the work: run it with --latency measured")
            first = 0 if seed_offset is None else seed_offset
            seeds = list(range(first, first + episodes))
            with console.status("running the episodes …") as st:
                rep, work = side_by_side(
                    names,
                    tasks,
                    sett,
                    seeds,
                    updates,
                    latency=policy,
                    config=run_config(ctx, config_file),
                    on_episode=lambda m, t, s: st.update(f"timing {m} on {t}, seed {s} …"),
                )
            if save_profile:
                rep["profile"] = str(profile_from(work, git_revision()).save(save_profile))
            if json_out:
                print(json.dumps(rep, indent=2))
            else:
                console.print(render(rep), highlight=False, soft_wrap=True)
                if save_profile:
                    console.print(f"wrote the latency profile {save_profile}")
            return
        setting = setting or "continuous"

        task_name = _task_for_object(object)
        obj = object_of_task(task_name)
        ck = load_checkpoint(checkpoint or default_path(obj), expect_object=obj)
        with console.status("timing the geometric path …"):
            report = measure(
                ck,
                task_name,
                setting,
                updates=updates,
                threads=threads,
                seed=2000 if seed_offset is None else seed_offset,
            )
        if json_out:
            print(json.dumps(report, indent=2))
        else:
            console.print(report)
