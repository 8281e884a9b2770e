"""`dualmanip train | corr-eval | latency`: the geometric path's training and benchmarks."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

console = Console()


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
        object: str = typer.Option(
            ..., "--object", "-o", help="Object (e.g. block_fish) or its task (block-placement)."
        ),
        steps: int = typer.Option(1500, min=1),
        frames: int = typer.Option(100, min=4, help="Rendered observations per camera (the paper: 100)."),
        seed: int = typer.Option(0),
        out: Path | None = typer.Option(None, help="Checkpoint path (default: the shipped one for this object)."),
        data_root: Path = typer.Option(Path("outputs/data"), help="Where the rendered dataset is cached."),
        normals: bool = typer.Option(
            False, "--normals", help="Oriented surface normals as input beside the coordinates (NetConfig.normals)."
        ),
    ) -> None:
        """Train (or resume) the correspondence network for one object; writes an atomic checkpoint."""
        from dualmanip.geometric.checkpoint import default_path
        from dualmanip.geometric.dataset import DatasetConfig, object_of_task
        from dualmanip.geometric.network import NetConfig
        from dualmanip.geometric.train import TrainConfig
        from dualmanip.geometric.train import train as run_train

        task = _task_for_object(object)
        obj = object_of_task(task)
        path = out or default_path(obj)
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
            data_bar = prog.add_task("render data", total=frames, info="")
            bar = prog.add_task(f"train {obj}", total=steps, info="")
            ck = run_train(
                task,
                path,
                cfg,
                data_root=data_root,
                on_data=lambda i, n: prog.update(data_bar, completed=i),
                on_step=lambda s, m: prog.update(
                    bar, completed=s, info=f"loss {m['loss']:.2f}  canon err {m['canon_err_mm']:.1f} mm"
                ),
            )
            prog.update(data_bar, completed=frames)
        console.print(
            f"wrote {path} (step {ck.step}; canonical error {ck.metrics.get('canon_err_mm', float('nan')):.1f} mm on the last batch)"
        )

    @app.command("corr-eval")
    def corr_eval(
        object: str = typer.Option(..., "--object", "-o"),
        setting: str = typer.Option("single-change", "--setting", "-s"),
        seeds: int = typer.Option(5, min=1, help="Episodes (seeds 1000 … 1000+N-1, disjoint from training)."),
        checkpoint: Path | None = typer.Option(None),
        no_baselines: bool = typer.Option(False, "--no-baselines", help="Skip ICP and CPD."),
        sinkhorn: str = typer.Option("dustbin", help="dustbin (default) | balanced: the measured comparison."),
        transfer: list[str] = typer.Option(
            [],
            "--transfer",
            help="Also score these contact read-outs on the same frames: canonical | affinity | local-rigid | rigid | part-rigid | deform.",
        ),
        json_out: bool = typer.Option(False, "--json"),
    ) -> None:
        """Contact-transfer error vs exact ground truth: the network, rigid ICP and non-rigid CPD."""
        from dualmanip.geometric.checkpoint import default_path, load_checkpoint
        from dualmanip.geometric.dataset import object_of_task
        from dualmanip.geometric.evaluate import evaluate
        from dualmanip.sim.tasks.registry import check_setting

        task = _task_for_object(object)
        check_setting(setting)
        obj = object_of_task(task)
        ck = load_checkpoint(checkpoint or default_path(obj), expect_object=obj)
        with console.status(f"evaluating {obj} / {setting} …"):
            from dualmanip.errors import UnknownNameError

            if sinkhorn not in ("dustbin", "balanced"):
                raise UnknownNameError("sinkhorn form", sinkhorn, ("dustbin", "balanced"))
            from typing import get_args, get_type_hints

            from dualmanip.geometric.tracker import TrackerConfig

            readouts = get_args(get_type_hints(TrackerConfig)["transfer"])
            for name in transfer:
                if name not in readouts:
                    raise UnknownNameError("contact read-out", name, readouts)
            report = evaluate(
                ck,
                task,
                setting,
                range(1000, 1000 + seeds),
                baselines=not no_baselines,
                sinkhorn=sinkhorn,
                transfers=tuple(transfer),
            )
        if json_out:
            print(json.dumps(report, indent=2))
        else:
            console.print(report)

    @app.command()
    def latency(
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
        task: str = typer.Option("block-placement", "--task", help="With --methods: the episode's task."),
        seed: int = typer.Option(0, "--seed", help="With --methods: the episode's seed."),
        json_out: bool = typer.Option(False, "--json"),
    ) -> None:
        """Adaptation latency: the geometric path per stage (default), or every method side by side (--methods)."""
        from dualmanip.geometric.checkpoint import default_path, load_checkpoint
        from dualmanip.geometric.dataset import object_of_task
        from dualmanip.geometric.latency import measure

        if methods is not None:
            from dualmanip.bench.latency import SIDE_BY_SIDE, render, side_by_side
            from dualmanip.errors import UnknownNameError
            from dualmanip.methods.registry import METHODS
            from dualmanip.sim.tasks.registry import check_setting, get_task

            names = SIDE_BY_SIDE if methods == "all" else tuple(m.strip() for m in methods.split(",") if m.strip())
            for m in names:
                if m not in METHODS:
                    raise UnknownNameError("method", m, METHODS)
            get_task(task)
            sett = check_setting(setting or "single-change")
            with console.status("running one episode per method …") as st:
                rep = side_by_side(names, task, sett, seed, updates, on_method=lambda m: st.update(f"timing {m} …"))
            if json_out:
                print(json.dumps(rep, indent=2))
            else:
                console.print(render(rep), highlight=False)
            return
        setting = setting or "continuous"

        task = _task_for_object(object)
        obj = object_of_task(task)
        ck = load_checkpoint(checkpoint or default_path(obj), expect_object=obj)
        with console.status("timing the geometric path …"):
            report = measure(ck, task, setting, updates=updates, threads=threads)
        if json_out:
            print(json.dumps(report, indent=2))
        else:
            console.print(report)
