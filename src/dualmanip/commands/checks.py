"""`dualmanip insertion-check`: the compliant insertion against placement by position alone."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

console = Console()


def _offsets(texts: list[str]) -> list[tuple[float, float, float]]:
    from dualmanip.errors import ConfigError

    out = []
    for t in texts:
        try:
            a, b, c = (float(x) for x in t.split(","))
        except ValueError:
            raise ConfigError(f"--offset {t!r}: give along,across,deeper in mm, e.g. 3,0,0") from None
        out.append((a, b, c))
    return out


def register(app: typer.Typer) -> None:
    @app.command("insertion-check")
    def insertion_check_cmd(
        task: list[str] = typer.Option(
            ["gpu-insertion", "ram-insertion", "fan-placement"], "--task", "-t", help="Assembly task(s)."
        ),
        seeds: int = typer.Option(2, min=1, help="Scenes 0 … N-1 (plus --seed-offset)."),
        seed_offset: int = typer.Option(0, "--seed-offset"),
        offset: list[str] = typer.Option(
            [], "--offset", help="Release offsets 'along,across,deeper' in mm (default: a set of nine)."
        ),
        out: Path | None = typer.Option(None, help="Write every trial as JSON here."),
        json_out: bool = typer.Option(False, "--json"),
    ) -> None:
        """Place each assembly part at the oracle's release moved by an offset, by position alone and with the
        compliant insertion, and count what seats (the oracle picks: this checks the shared place primitive)."""
        from dualmanip.sim.insertion_check import DEFAULT_OFFSETS_MM, InsertionTrial, insertion_check

        offsets = _offsets(offset) if offset else list(DEFAULT_OFFSETS_MM)

        def progress(r: InsertionTrial) -> None:
            if not json_out:
                mark = "seated" if r.success else r.failure
                console.print(f"  {r.task} seed {r.seed} {r.offset_mm} {r.mode}: {mark}", highlight=False)

        trials = list(insertion_check(task, range(seed_offset, seed_offset + seeds), offsets, on_trial=progress))
        rows = [t.to_dict() for t in trials]
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(rows, indent=1))
        if json_out:
            print(json.dumps(rows, indent=1))
            return
        table = Table(title="seated, of the scenes (by position | compliant)")
        table.add_column("offset mm (along, across, deeper)")
        for t in task:
            table.add_column(t, justify="center")
        for off in offsets:
            cells = []
            for t in task:
                mine = [r for r in trials if r.task == t and r.offset_mm == off]
                pos = sum(r.success for r in mine if r.mode == "position")
                comp = sum(r.success for r in mine if r.mode == "compliant")
                cells.append(f"{pos} | {comp} of {len(mine) // 2}")
            table.add_row(str(tuple(round(x, 1) for x in off)), *cells)
        console.print(table)
        peaks = [r.peak_force_n for r in trials if r.peak_force_n is not None]
        if peaks:
            console.print(f"largest force the compliant phase read: {max(peaks):.1f} N")
        if out is not None:
            console.print(f"wrote {out}")
