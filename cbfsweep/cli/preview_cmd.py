"""``cbfsweep preview``: the setup of a scenario before a sweep, as a figure and numbers."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from ..core.config import load_scenario
from ..pipeline.preview import DEFAULT_R_O, Preview, file_radius, preview_scenario
from .common import (
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    print_json,
    strict_float,
    write_atomically,
)
from .options import JsonOption, VerboseOption

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()

#: What ``--out`` writes: matplotlib picks the format by the suffix.
FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


@app.command()
def preview(
    out: Annotated[
        Path,
        typer.Option("--out", help="Write the setup figure to this .png (.svg, .pdf)."),
    ],
    scenario: Annotated[
        Path | None,
        typer.Option("--scenario", help="TOML file whose [scenario] overrides defaults."),
    ] = None,
    r_o: Annotated[
        float | None,
        typer.Option(
            "--r-o",
            parser=strict_float,
            help=f"Obstacle 0's radius [m], > 0 (default: of the file's [grid] r_o, the one "
            f"nearest {DEFAULT_R_O:g}; else {DEFAULT_R_O:g}).",
        ),
    ] = None,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Draw the nominal tool path, the obstacles and the arm, and check the setup (no run).

    Prints each obstacle's clearance to the start pose and its closest approach to the path,
    with a warning for an obstacle far from the path or a start pose within 5 cm of one.
    """
    configure_logging(verbose)
    with cli_errors({"r_o": "--r-o"}):
        check_output_path(out, FIGURE_SUFFIXES, option="--out")
        radius = file_radius(scenario) if r_o is None else r_o
        result = preview_scenario(load_scenario(scenario), radius)
        from ..render.figures import save
        from ..render.preview import draw_preview

        figure = draw_preview(result)
        write_atomically(out, lambda path: save(figure, path), option="--out")
    if json_out:
        print_json({**result.as_dict(), "figure": str(out)})
        return
    _print_table(result)
    for warning in result.warnings:
        console.print(f"[yellow]warning:[/] {escape(warning)}")
    console.print(f"figure written to {escape(str(out))}")


def _print_table(result: Preview) -> None:
    """One row per obstacle: start clearances and closest approach."""
    table = Table(
        title=f"scenario {result.scenario_hash}, r_o = {result.r_o:g} m, r_ee = "
        f"{result.scenario.r_ee:g} m"
    )
    for name in ("obstacle", "radius [m]", "start: tool sphere [m]"):
        table.add_column(escape(name), justify="right")
    if result.protects_arm:
        table.add_column(escape("start: closest body [m]"), justify="right")
    for name in ("closest approach [m]", "at t [s]", "surface to path [m]"):
        table.add_column(escape(name), justify="right")
    for o in result.obstacles:
        cells = [
            f"{o.index}" + (" (moving)" if o.moving else ""),
            f"{o.radius:g}",
            f"{o.start_clearance:.4f}",
        ]
        if result.protects_arm:
            cells.append(f"{o.start_clearance_arm:.4f} ({escape(str(o.start_closest_body))})")
        cells += [
            f"{o.approach_distance:.4f}",
            f"{o.approach_time:.3f}",
            f"{o.approach_distance - o.radius:.4f}",
        ]
        table.add_row(*cells)
    console.print(table)
