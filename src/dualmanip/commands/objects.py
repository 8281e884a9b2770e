"""`dualmanip object add | list | remove`: a user's own objects (see docs/own-objects.md)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

console = Console()

object_app = typer.Typer(
    help="Your own objects: a mesh in, a simulator object and its tasks out.", no_args_is_help=True
)


def _region(text: str | None) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
    """``cx,cy,cz,hx,hy,hz`` (metres, the rest frame) → (centre, half extents)."""
    if text is None:
        return None
    from dualmanip.errors import ConfigError

    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 6 or min(v[3:]) <= 0:
        raise ConfigError(f"--grasp-region {text!r}: give cx,cy,cz,hx,hy,hz in metres (half extents > 0)")
    return (v[0], v[1], v[2]), (v[3], v[4], v[5])


@object_app.command("add")
def add(
    mesh: Path = typer.Option(..., "--mesh", help="Any mesh trimesh reads: OBJ, PLY, STL, GLB, …"),
    name: str = typer.Option(..., "--name", help="Lower-case name; its tasks are place-NAME-in-bowl/-on-plate."),
    scale: float = typer.Option(1.0, "--scale", help="Multiplies the file's units to give metres."),
    up: str = typer.Option("z", "--up", help="The file's axis that points up: x, y, z, -x, -y, -z, or 'stable'."),
    mass_kg: float = typer.Option(0.1, "--mass", min=0.005, max=2.0, help="Mass (kg)."),
    friction: float = typer.Option(1.0, "--friction", min=0.1, max=3.0),
    collision: str = typer.Option("coacd", "--collision", help="coacd: convex decomposition | hull: one hull."),
    grasp_region: str | None = typer.Option(
        None, "--grasp-region", help="The part to grasp by: cx,cy,cz,hx,hy,hz (m) in the rest frame."
    ),
    description: str = typer.Option("", "--description", help="What the planner and segmenter are told."),
    force: bool = typer.Option(False, "--force", help="Replace an object of that name (and its network)."),
) -> None:
    """Prepare a mesh as a simulator object in the user directory; its tasks appear in `dualmanip tasks`."""
    from dualmanip.objects.prepare import PrepareOptions, add_object

    opts = PrepareOptions(
        scale=scale,
        up=up,
        mass_kg=mass_kg,
        friction=friction,
        collision=collision,
        grasp_region=_region(grasp_region),
        description=description,
    )
    with console.status(f"preparing {mesh.name} (rest pose, {collision} contact parts) …"):
        spec = add_object(mesh, name, opts, force=force)
    ext = " x ".join(f"{100 * e:.1f}" for e in spec.extents_m)
    console.print(
        f"added {spec.name}: {ext} cm, {spec.hulls} contact part(s), "
        f"{'textured' if spec.textured else 'plain colour'}, in {spec.folder}\n"
        f"tasks: place-{spec.name}-in-bowl, place-{spec.name}-on-plate; "
        f"next: dualmanip train --object {spec.name}"
    )
    from dualmanip.objects.prepare import SELF_MATCH_WARN_M

    alike = [a for a, d in zip("xyz", spec.self_match_m, strict=True) if d < SELF_MATCH_WARN_M]
    if alike:
        console.print(
            f"[yellow]note:[/] {spec.name} matches itself turned half a turn about its {', '.join(alike)} "
            f"{'axis' if len(alike) == 1 else 'axes'} "
            f"(within {1e3 * min(spec.self_match_m):.1f} mm): depth alone cannot tell its ends apart, and the "
            "confidence check cannot refuse a match made end for end; give it its own network, or grasp it "
            "where either end will do"
        )


@object_app.command("list")
def list_() -> None:
    """The objects in the user directory, with their size and whether their network is trained."""
    from dualmanip.objects.store import checkpoint_path, home, list_objects

    objs = list_objects()
    if not objs:
        console.print(f"no objects in {home()} yet: dualmanip object add --mesh PATH --name NAME")
        return
    for o in objs:
        trained = "trained" if checkpoint_path(o.name).exists() else "not trained"
        ext = " x ".join(f"{100 * e:.1f}" for e in o.extents_m)
        console.print(f"{o.name:16s} {ext} cm  {o.hulls} part(s)  {trained}  from {o.source}")


@object_app.command("remove")
def remove(name: str = typer.Argument(...)) -> None:
    """Delete an object, its network and its rendered data."""
    from dualmanip.objects.store import remove_object

    for p in remove_object(name):
        console.print(f"removed {p}")


def register(app: typer.Typer) -> None:
    app.add_typer(object_app, name="object")
