"""`dualmanip bench`: the paper's evaluation grid, resumable, with Tables I–III and plots."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from dualmanip.commands.runtime import (
    CONFIG_HELP,
    INTERACTION_HELP,
    LATENCY_HELP,
    OVERRIDES,
    PROFILE_HELP,
    check_interaction,
)

if TYPE_CHECKING:
    from dualmanip.bench.store import EpisodeRow

console = Console()
DEFAULT_DIR = Path("outputs/bench")


def report(rows: list[EpisodeRow], out: Path) -> list[Path]:
    """Write Tables I–III (Markdown + CSV, and all three in tables.md), the failures by class with the
    placement errors (failures.md, also in tables.md) and the plots; return the paths."""
    from dualmanip.bench.failures import failure_table, refusal_table
    from dualmanip.bench.grid import tasks_by_category
    from dualmanip.bench.paper import comparison_table
    from dualmanip.bench.plots import latency_plot, success_plot
    from dualmanip.bench.tables import table_i, table_ii, table_iii

    cats = tasks_by_category()
    tables = {"table_i": table_i(rows, cats), "table_ii": table_ii(rows, cats["general"]), "table_iii": table_iii(rows)}
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for name, t in tables.items():
        for ext, text in (("md", t.markdown()), ("csv", t.csv())):
            p = out / f"{name}.{ext}"
            p.write_text(text)
            files.append(p)
    n = len(rows)
    crashed = sum(r.crashed for r in rows)
    revs = sorted({r.git_rev for r in rows})
    head = f"{n} episodes ({crashed} crashed), git {', '.join(revs) or '—'}\n\n"
    failures = (
        "**Failures by class, and placement errors against the simulator's truth (median mm: the in-hand "
        "estimate's centre at the release, the release's centre, the arm's TCP, where it came to rest "
        "across)**\n\n" + failure_table(rows) + "\n"
    )
    if refusals := refusal_table(rows):
        failures += (
            "\n**Initial-grasp candidates refused, and the share each feasibility check refused first (every "
            "method, every episode)**\n\n" + refusals + "\n"
        )
    (out / "failures.md").write_text(failures)
    files.append(out / "failures.md")
    (out / "paper_comparison.md").write_text(
        "**This store beside the paper (a cell agrees when the paper's rate lies in this run's 95 % Wilson "
        "interval)**\n\n" + comparison_table(rows)
    )
    files.append(out / "paper_comparison.md")
    combined = out / "tables.md"
    combined.write_text(head + "\n".join(t.markdown() for t in tables.values()) + "\n" + failures)
    files.append(combined)
    files.append(success_plot(rows, out / "success.png"))
    files.append(latency_plot(rows, out / "latency.png"))
    return files


def store_labels(a: Path, b: Path) -> tuple[str, str]:
    """Column labels for two stores: their folders' names, or their file names when the folders match."""
    if a.parent.name and a.parent.name != b.parent.name:
        return a.parent.name, b.parent.name
    return a.stem or "A", b.stem or "B"


def register(app: typer.Typer) -> None:
    @app.command(context_settings=OVERRIDES)
    def bench(
        ctx: typer.Context,
        trials: int = typer.Option(15, min=1, help="Trials per cell (seeds seed-offset … seed-offset+trials-1)."),
        quick: bool = typer.Option(False, "--quick", help="A few cells, one trial, its own store: a smoke run."),
        task: list[str] = typer.Option([], "--task", "-t", help="Only these tasks (repeatable)."),
        setting: list[str] = typer.Option([], "--setting", "-s", help="Only these settings (repeatable)."),
        method: list[str] = typer.Option([], "--method", "-m", help="Only these methods (repeatable)."),
        workers: int = typer.Option(1, min=1, help="Local worker processes (mind the cores: each runs physics)."),
        ray_address: str | None = typer.Option(None, help="Run on a Ray cluster: auto | HOST:PORT."),
        store: Path | None = typer.Option(None, help="SQLite result store (default: OUT/results.sqlite)."),
        out: Path = typer.Option(DEFAULT_DIR, help="Where the store, tables and plots go."),
        seed_offset: int = typer.Option(0, help="First seed of every cell."),
        max_episode_s: float | None = typer.Option(
            None, help="Cap on simulated seconds per episode (default: each task's own limit)."
        ),
        report_only: bool = typer.Option(False, "--report-only", help="Rebuild tables and plots from the store."),
        latency: str = typer.Option("measured", "--latency", help=LATENCY_HELP),
        latency_profile: Path | None = typer.Option(None, "--latency-profile", help=PROFILE_HELP),
        interaction: str = typer.Option("shared", "--interaction", help=INTERACTION_HELP),
        config_file: Path | None = typer.Option(None, "--config", help=CONFIG_HELP),
        mix_configs: bool = typer.Option(
            False, "--mix-configs", help="Let the store take rows of another configuration (each row keeps its own)."
        ),
    ) -> None:
        """Run the benchmark grid (resuming a stopped run), then write Tables I–III and the plots. Any config
        field can be overridden after the options (`--dualmanip.tracker.readout.name rigid`)."""
        from dualmanip.bench.executor import run_local, run_ray
        from dualmanip.bench.grid import QUICK_CELLS, episodes, paper_cells
        from dualmanip.bench.store import ResultStore, check_writable
        from dualmanip.commands.runtime import latency_policy, run_config
        from dualmanip.config import digest

        if quick:
            cells, trials = QUICK_CELLS, 1
            store = store or out / "quick.sqlite"
        else:
            cells = paper_cells(task or None, setting or None, method or None)
        store = store or out / "results.sqlite"
        check_writable(store)
        policy = latency_policy(latency, latency_profile)
        check_interaction(interaction)
        cfg = run_config(ctx, config_file)
        specs = episodes(
            cells,
            trials,
            seed_offset=seed_offset,
            max_episode_s=max_episode_s,
            latency=policy,
            interaction=interaction,
            config=cfg,
        )
        store_config = {
            "max_episode_s": max_episode_s,
            "latency": policy.describe(),
            "interaction": interaction,
            "config": "mixed" if mix_configs else digest(cfg),
        }
        wanted = {s.key for s in specs}
        if report_only:  # read only: any store this version can read, whatever configuration made it
            from dualmanip.bench.store import read_store

            _, stored = read_store(store)
            kept = [r for r in stored if r.key in wanted]
            console.print(f"bench --report-only: {len(kept)} episodes of the chosen cells and seeds in {store}")
            _write_report(kept, out, quick)
            return
        db = ResultStore(store, store_config)
        done = db.keys() & wanted
        pending = [s for s in specs if s.key not in done]
        seeds = sorted({s.seed for s in specs})
        console.print(
            f"bench: {len(cells)} cells × {trials} trials = {len(specs)} episodes, seeds {seeds[0]}…{seeds[-1]}; "
            f"{len(done)} already in {store}, {0 if report_only else len(pending)} to run"
        )
        if pending and not report_only:
            runner = run_ray(pending, ray_address) if ray_address else run_local(pending, workers)
            cols = (
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[last]}"),
            )
            t0, n_ok, n_run = time.perf_counter(), 0, 0
            every = max(1, len(pending) // 20)  # a log (no terminal) gets a line every 5 %
            try:
                with Progress(*cols, console=console) as prog:
                    bar = prog.add_task("episodes", total=len(pending), last="")
                    for row in runner:
                        db.add(row)
                        n_ok += row.success
                        mark = "crashed" if row.crashed else ("ok" if row.success else "fail")
                        prog.update(bar, advance=1, last=f"{row.method} {row.task} {row.setting} s{row.seed}: {mark}")
                        n_run += 1
                        if not console.is_terminal and (n_run % every == 0 or n_run == len(pending)):
                            console.print(_progress_line(n_run, len(pending), time.perf_counter() - t0))
            except KeyboardInterrupt:
                n_stored = len(db.keys() & wanted)
                console.print(f"interrupted: {n_stored}/{len(specs)} episodes stored in {store}; rerun to resume")
                raise typer.Exit(130) from None
            console.print(f"ran {len(pending)} episodes in {time.perf_counter() - t0:.0f} s wall ({n_ok} successes)")
        rows = [r for r in db.rows() if r.key in wanted]
        db.close()
        _write_report(rows, out, quick)


def _progress_line(done: int, total: int, elapsed_s: float) -> str:
    """One plain progress line, for a log: episodes done, wall time so far, and the time left at this pace."""
    left_s = elapsed_s / done * (total - done)
    return f"  {done}/{total} episodes, {elapsed_s / 60:.1f} min, ETA {left_s / 60:.1f} min"


def _write_report(rows: list[EpisodeRow], out: Path, quick: bool) -> None:
    where = out if not quick else out / "quick"
    files = report(rows, where)
    console.print(where.joinpath("tables.md").read_text())
    for f in files:
        console.print(f"  wrote {f}")


def register_compare(app: typer.Typer) -> None:
    @app.command()
    def compare(
        store_a: Path = typer.Argument(..., help="First result store (.sqlite)."),
        store_b: Path | None = typer.Argument(None, help="Second result store (default: the first)."),
        method: str | None = typer.Option(None, "--method", help="Pair this method's rows (of the first store) …"),
        against: str | None = typer.Option(None, "--against", help="… with this method's (of the second store)."),
        exact: bool = typer.Option(
            False, "--exact", help="Also list paired rows that differ in any field (wall-clock fields aside)."
        ),
        ignore: list[str] = typer.Option([], "--ignore", help="With --exact: also ignore this field (repeatable)."),
        json_out: bool = typer.Option(False, "--json"),
    ) -> None:
        """Two stores seed by seed (or two methods of one store, scene by scene): per cell the successes, the
        discordant pairs and the sign-test p-value."""
        import json
        from dataclasses import asdict

        from dualmanip.bench.compare import WALL_FIELDS, compare_cells, one_method, render, row_differences
        from dualmanip.bench.store import read_store
        from dualmanip.errors import ConfigError

        if (method is None) != (against is None):
            raise ConfigError("--method and --against go together: the two methods to pair scene by scene")
        if store_b is None and method is None:
            raise ConfigError("give two stores, or one store with --method A --against B")
        store_b = store_b or store_a
        (cfg_a, rows_a), (cfg_b, rows_b) = read_store(store_a), read_store(store_b)
        labels = store_labels(store_a, store_b)
        if method is not None and against is not None:
            pair = f"{method}/{against}"
            rows_a, rows_b, labels = (
                one_method(rows_a, method, pair),
                one_method(rows_b, against, pair),
                (method, against),
            )
            if not rows_a or not rows_b:
                raise ConfigError(f"no rows of {method if not rows_a else against!r} to pair")
        cells = compare_cells(rows_a, rows_b)
        diffs = row_differences(rows_a, rows_b, ignore=(*WALL_FIELDS, *ignore)) if exact else {}
        if json_out:
            out = {
                "a": {"store": str(store_a), "run_config": cfg_a},
                "b": {"store": str(store_b), "run_config": cfg_b},
                "cells": [asdict(c) for c in cells],
            }
            if exact:
                out["differing_rows"] = [{"key": list(k), "fields": v} for k, v in diffs.items()]
            print(json.dumps(out, indent=2))
        else:
            console.print(render(cells, *labels), highlight=False, soft_wrap=True)
            if exact:
                n = sum(c.pairs for c in cells)
                print(f"{n - len(diffs)} of {n} paired rows identical (ignoring {', '.join((*WALL_FIELDS, *ignore))})")
                for k, v in diffs.items():
                    print(f"  {' '.join(map(str, k))}: {', '.join(v)}")


def register_change_report(app: typer.Typer) -> None:
    @app.command("change-report")
    def change_report(
        task: list[str] = typer.Option([], "--task", "-t", help="Tasks (repeatable; default: the three general ones)."),
        setting: list[str] = typer.Option([], "--setting", "-s", help="single-change | continuous (default both)."),
        seeds: int = typer.Option(8, min=1, help="Seeds per task and setting."),
        seed_offset: int = typer.Option(0, "--seed-offset", help="First seed."),
        json_out: bool = typer.Option(False, "--json"),
    ) -> None:
        """How large each task's scene change is at the grasp contacts: displacement and non-rigid residual."""
        import json

        from dualmanip.bench.grid import DYNAMIC_SETTINGS, tasks_by_category
        from dualmanip.errors import UnknownNameError
        from dualmanip.sim.change_report import change_size, summary, to_dicts
        from dualmanip.sim.tasks.registry import get_task

        tasks = task or tasks_by_category()["general"]
        for t in tasks:
            get_task(t)
        for s in setting:
            if s not in DYNAMIC_SETTINGS:
                raise UnknownNameError("dynamic setting", s, DYNAMIC_SETTINGS)
        settings = setting or list(DYNAMIC_SETTINGS)
        runs = [(t, s, k) for t in tasks for s in settings for k in range(seed_offset, seed_offset + seeds)]
        rows = []
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), console=console) as prog:
            bar = prog.add_task("scene changes", total=len(runs))
            for t, s, k in runs:
                rows.append(change_size(t, s, k))
                prog.update(bar, advance=1, description=f"{t} {s} seed {k}")
        summ = summary(rows)
        if json_out:
            print(json.dumps({"summary": summ, "episodes": to_dicts(rows)}, indent=2))
            return
        print(
            f"{'task / setting':<34} {'seeds':>5} {'displacement mm':>17} {'rotation deg':>14} "
            f"{'residual mm':>13} {'part resid. mm':>15}   (median / p90)"
        )
        for cell, d in summ.items():
            print(
                f"{cell:<34} {d['seeds']:>5.0f} {d['displacement_mm_median']:>8.1f} / {d['displacement_mm_p90']:<6.1f} "
                f"{d['rotation_deg_median']:>6.1f} / {d['rotation_deg_p90']:<5.1f} {d['residual_mm_median']:>5.1f} / "
                f"{d['residual_mm_p90']:<5.1f} {d['part_residual_mm_median']:>6.1f} / {d['part_residual_mm_p90']:<5.1f}"
            )
