"""``cbfsweep offgrid | loso-regret | grid-partial | grid-subset``: a family model checked.

offgrid → the off-grid check points, each with its 196-run grid, a prediction and a local
search; loso-regret → ``train --loso``'s held-out runs scored against every run known at their
point; grid-partial and grid-subset → the same against a brute-force grid that may be
unfinished (:mod:`cbfsweep.search.offgrid`, :mod:`cbfsweep.search.family_regret`;
docs/search.md, "The default family").
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

from ..pipeline.dataset import read_dataset, write_dataset
from ..pipeline.surrogate import GainModel
from ..results.json_files import check_shape, read_json_file
from ..search.family_regret import grid_partial, grid_subset, loso_regret
from ..search.offgrid import check_off_grid, sweep_off_grid
from ..search.refine import check_refine_budget
from .common import MAX_COUNT, cli_errors, configure_logging, console, print_json
from .options import MAX_REFINE, DbOption, JsonOption, VerboseOption

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()

#: The fields of ``train --loso --json`` and ``build-dataset --json`` these commands read.
_FOLDS = {
    "loso_folds": [
        {"scenario_hash": "string", "r_o": "number", "k1": "number", "k2": "number"}
        | {"good_run": "boolean"}
    ]
}
_SEARCHES = {
    "per_search": [
        {"scenario_hash": "string", "r_o": "number", "run_id": "string?"}
        | {"k1": "number?", "k2": "number?"}
    ]
}
TrainJsonOption = Annotated[
    Path,
    typer.Option("--train-json", help="The output of cbfsweep train --loso --json."),
]


def _folds(path: Path) -> list[dict[str, Any]]:
    data = check_shape(read_json_file(path), _FOLDS, source=str(path))
    return list(data["loso_folds"])


@app.command()
def offgrid(
    model_path: Annotated[
        Path, typer.Option("--model", help="The family's model file (cbfsweep train).")
    ],
    db: Annotated[
        Path,
        typer.Option("--db", help="Database of the points' grids and refinements (created)."),
    ],
    directory: Annotated[
        Path, typer.Option("--dir", help="Folder of the points' scenario and grid files.")
    ],
    refine: Annotated[
        int,
        typer.Option("--refine", max=MAX_REFINE, help="Simulations of each local search, ≥ 1."),
    ] = 8,
    jobs: Annotated[
        int, typer.Option("--jobs", min=1, max=MAX_COUNT, help="Parallel simulations.")
    ] = 2,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """At each off-grid check point: sweep its 196-run grid, then predict, simulate and refine.

    Each answer is scored together with the point's grid and divided by its best; the goals
    are ≥ 0.9 and a good run without refinement, ≥ 0.97 with it. Rerun: nothing simulated.
    """
    configure_logging(verbose)
    with cli_errors():
        check_refine_budget(refine)
        model = GainModel.load(model_path)
        sweep_off_grid(db, directory, jobs)
        result = check_off_grid(model, db, directory, refine, label=str(model_path))
    if json_out:
        print_json(result)
        return
    for point in result["points"]:
        console.print(
            f"phase {point['obstacle_phase']:g}, t_move {point['t_move']:g} s, r_o "
            f"{point['r_o']:g} m: predicted ({point['k1']:.4g}, {point['k2']:.4g}) "
            f"{point['outcome']}, {point['ratio']:.3f} of the grid best "
            f"({point['grid_best_k1']:g}, {point['grid_best_k2']:g}); --refine {refine}: "
            f"({point['refined_k1']:.4g}, {point['refined_k2']:.4g}) "
            f"{point['refined_ratio']:.3f} in {point['simulations']} simulations"
        )
    console.print(
        f"least ratio {result['ratio_min']:.3f} (goal met: {result['goal_predicted']}); "
        f"refined {result['refined_ratio_min']:.3f} (goal met: {result['goal_refined']})"
    )


@app.command("loso-regret")
def loso_regret_command(
    train_json: TrainJsonOption,
    db: DbOption,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Score each held-out run of train --loso against every run the database holds at its
    point and radius: the regret where the database has no grid (a family built by search)."""
    configure_logging(verbose)
    with cli_errors():
        result = {"train_json": str(train_json), **loso_regret(_folds(train_json), db)}
    if json_out:
        print_json(result)
        return
    mean, worst = result["regret_mean"], result["regret_max"]
    console.print(
        f"LOSO against the best run known at each point: {result['good']}/{result['runs']} "
        f"good, regret mean {mean:.3%}, max {worst:.3%}"
        if not math.isnan(mean)
        else f"LOSO: {result['good']}/{result['runs']} good, no good run known to compare with"
    )


@app.command("grid-partial")
def grid_partial_command(
    build_json: Annotated[
        Path, typer.Option("--build-json", help="The output of cbfsweep build-dataset --json.")
    ],
    train_json: TrainJsonOption,
    db: DbOption,
    grid_db: Annotated[
        Path, typer.Option("--grid-db", help="Database of the brute-force grid (may be partial).")
    ],
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """The search's answers and the held-out runs, each scored against the brute-force grid of
    its (point, r_o), at every one whose 196 grid runs are all in --grid-db."""
    configure_logging(verbose)
    with cli_errors():
        build = check_shape(read_json_file(build_json), _SEARCHES, source=str(build_json))
        result = grid_partial(build["per_search"], _folds(train_json), db, grid_db)
    if json_out:
        print_json(result)
        return
    console.print(
        f"{result['searches_with_grid']}/{result['searches']} searches with a complete grid: "
        f"search answer / grid best mean {result['search_ratio_mean']}, min "
        f"{result['search_ratio_min']}; LOSO regret vs the grid mean "
        f"{result['loso_regret_mean']}, max {result['loso_regret_max']}"
    )


@app.command("grid-subset")
def grid_subset_command(
    grid_db: Annotated[Path, typer.Option("--grid-db", help="Database of the brute-force grid.")],
    table: Annotated[Path, typer.Option("--table", help="A family's training table.")],
    out: Annotated[Path, typer.Option("--out", help="Table to write (.csv or .parquet).")],
    radii: Annotated[
        int, typer.Option("--radii", min=1, max=MAX_COUNT, help="Radii of a complete point.")
    ] = 5,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Write the table's rows at the points whose brute-force grid is complete in --grid-db:
    a partial family grid compared on the points it finished (train --loso --db GRID)."""
    configure_logging(verbose)
    with cli_errors():
        subset, points = grid_subset(read_dataset(table), grid_db, radii)
        write_dataset(subset, out)
    if json_out:
        print_json({"out": str(out), "points": points, "rows": len(subset)})
        return
    console.print(f"{out}: the {points} point(s) whose grid is complete in {grid_db}")
