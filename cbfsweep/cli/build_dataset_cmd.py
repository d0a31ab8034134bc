"""``cbfsweep build-dataset``: a scenario family's training table by search, one per point × r_o."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from ..core.cbf import AUTO
from ..core.config import RunSpec, Scenario, load_scenario, read_toml
from ..exceptions import ConfigError
from ..pipeline.grids import Grid
from ..pipeline.sweep import check_specs
from ..results.store import Store
from ..search import DEFAULT_BUDGET
from ..search.build_dataset import BuildProgress, BuiltDataset, FamilySearch
from ..search.modes import SearchSettings
from ..search.robust_search import RobustSearch
from .common import (
    EXIT_NOT_GOOD,
    MAX_COUNT,
    ProgressLines,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    err_console,
    print_json,
)
from .options import DbOption, JsonOption, VerboseOption
from .search_setup import (
    AlphaOption,
    EffortOption,
    GammaOption,
    IOption,
    JOption,
    MarginOption,
    RatioOption,
    RobustOption,
    RobustOptions,
    SamplesOption,
    SearchSeedOption,
    SearchStrategyOption,
    quiet_optuna,
    robust_search_of,
    search_settings,
)

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


FamilyUncertaintyOption = Annotated[
    Path | None,
    typer.Option(
        "--uncertainty",
        help="--robust: TOML file with an [uncertainty] table (default: the --family file's).",
    ),
]
FamilyOption = Annotated[
    Path,
    typer.Option("--family", help="Grid file with [grid.scenario] axes (docs/grids.md)."),
]
BuildOutOption = Annotated[
    Path, typer.Option("--out", help="Training table to write (.csv or .parquet).")
]
BuildBudgetOption = Annotated[
    int | None,
    typer.Option(
        "--budget",
        max=MAX_COUNT,
        help=f"Most simulations per (point, r_o) (greedy: none; others: {DEFAULT_BUDGET}).",
    ),
]
BuildTopKOption = Annotated[
    int, typer.Option("--top-k", max=MAX_COUNT, help="Runs kept per (point, r_o), best first.")
]
WarmStartOption = Annotated[
    str,
    typer.Option(
        "--warm-start",
        help="neighbour: start each search from its nearest finished neighbour's best gains; "
        "none: every search cold.",
    ),
]


@app.command("build-dataset")
def build_dataset(
    family: FamilyOption,
    db: DbOption,
    out: BuildOutOption,
    strategy: SearchStrategyOption = "greedy",
    budget: BuildBudgetOption = None,
    top_k: BuildTopKOption = 5,
    warm_start: WarmStartOption = "neighbour",
    seed: SearchSeedOption = 0,
    gamma: GammaOption = None,
    i: IOption = None,
    j: JOption = None,
    ratio: RatioOption = None,
    effort: EffortOption = "ctrl_effort",
    solver: Annotated[str, typer.Option("--solver", help="QP path of the runs.")] = AUTO,
    robust: RobustOption = False,
    samples: SamplesOption = None,
    uncertainty: FamilyUncertaintyOption = None,
    alpha: AlphaOption = None,
    margin: MarginOption = None,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Build a family's training table by search: one real search per (scenario point × r_o).

    Every simulation is an ordinary run of --db (rerun to resume: finished searches are read back, not simulated); the table has dataset's columns plus the family's features and scenario_hash; the cost is reported against the brute-force grid. With --robust, each proposal also runs on --samples N sampled plants of its point (drawn with --seed) and the searches rank by the robust score.
    """  # noqa: E501
    from ..pipeline.dataset import FORMATS, write_dataset
    from ..search.build_dataset import (
        build_family_dataset,
        check_warm_start,
        family_searches,
        search_space_of,
    )

    configure_logging(verbose)
    if strategy in ("tpe", "cmaes"):
        quiet_optuna(verbose)
    with cli_errors():
        settings = search_settings(strategy, budget, seed, effort, gamma, i, j, ratio)
        check_warm_start(warm_start)
        if isinstance(top_k, bool) or top_k < 1:
            raise ConfigError(f"--top-k must be a positive integer, got {top_k}")
        check_output_path(out, FORMATS, option="--out")
        grid, base = _family_grid(family)
        search_space_of(grid)
        searches = family_searches(grid, base)
        given = RobustOptions(robust, samples, uncertainty, alpha, margin)
        robust_search = robust_search_of(given, seed, effort, family)
        settings = dataclasses.replace(settings, robust=robust_search)
        resolved = _check_points(grid, searches, solver, robust_search)
        with Store.create_or_open(db) as store:
            if json_out:
                built = build_family_dataset(
                    store,
                    grid,
                    searches,
                    settings,
                    resolved,
                    top_k=top_k,
                    warm_start=warm_start,
                )
            else:
                built = _build_with_progress(
                    store, grid, searches, settings, resolved, (top_k, warm_start)
                )
        if len(built.table):
            write_dataset(built.table, out)
            built = dataclasses.replace(built, out=out)
    _print_built(built, json_out)
    if built.out is None:
        raise typer.Exit(EXIT_NOT_GOOD)


def _check_points(
    grid: Grid, searches: list[FamilySearch], solver: str, robust: RobustSearch | None
) -> str:
    """Every scenario point (and its sampled plants with ``robust``) checked before anything
    is written; the resolved solver."""
    resolved = solver
    specs = [RunSpec(r, 1.0, 1.0) for r in grid.radii]
    for point in {s.scenario_hash: s.point for s in searches}.values():
        where = ", ".join(f"{name} = {value:g}" for name, value in point.features.items())
        scenarios = [("", point.scenario)]
        if robust is not None:
            seed = robust.samples.seed
            scenarios += [
                (f"sample {tag.index} of seed {seed}: ", sampled)
                for sampled, tag in robust.samples.tags(point.scenario)
            ]
        for what, scenario in scenarios:
            try:
                resolved = check_specs(scenario, solver, specs)
            except ConfigError as exc:  # ScenarioError too: say which point
                prefix = f"grid {grid.name}: scenario point ({where}): {what}"
                raise exc.prefixed(prefix) from None
    return resolved


def _family_grid(family: Path) -> tuple[Grid, Scenario]:
    """The family's grid and base scenario (its ``[scenario]`` table, else the default)."""
    from ..pipeline.grids import load_grid

    if not family.is_file():
        raise ConfigError(f"--family {family}: no such file")
    grid = load_grid(str(family))
    base = load_scenario(family) if "scenario" in read_toml(family) else Scenario()
    return grid, base


def _build_with_progress(
    store: Store,
    grid: Grid,
    searches: list[FamilySearch],
    settings: SearchSettings,
    solver: str,
    kept: tuple[int, str],
) -> BuiltDataset:
    """``build-dataset``'s searches with a rich bar on a terminal, plain lines elsewhere
    (``kept``: the top k and the warm start)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    from ..search.build_dataset import build_family_dataset

    def build(progress: Callable[[BuildProgress], None]) -> BuiltDataset:
        return build_family_dataset(
            store,
            grid,
            searches,
            settings,
            solver,
            top_k=kept[0],
            warm_start=kept[1],
            progress=progress,
        )

    def what(state: BuildProgress) -> str:
        last = ""
        if state.step is not None:
            run = state.step.run
            last = f"; last κ1 = {run.k1:g}, κ2 = {run.k2:g} {run.status}"
        return (
            f"{state.search.label()}: {state.simulations} simulations ({state.new_runs} new){last}"
        )

    if not err_console.is_terminal:
        lines = ProgressLines(err_console)
        return build(
            lambda state: lines.show(
                f"build-dataset: {state.finished}/{state.total} searches, {what(state)}",
                final=state.finished == state.total,
            )
        )
    bar = Progress(
        TextColumn("[bold]build-dataset"),
        BarColumn(bar_width=24),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[what]}"),
        console=err_console,
        transient=True,
    )
    with bar:
        task = bar.add_task("searches", total=len(searches), what="")
        return build(lambda state: bar.update(task, completed=state.finished, what=what(state)))


def _print_built(built: BuiltDataset, json_out: bool) -> None:
    payload = built.as_dict()
    if json_out:
        print_json(payload)
        return
    features = payload["features"]
    view = Table(show_header=True, header_style="bold")
    for column in [*features, "r_o", "warm from", "κ1", "κ2", "score", "outcome", "sims"]:
        view.add_column(column, justify="right")
    for row in payload["per_search"]:
        warm = (
            "—"
            if row["warm_from"] is None
            else f"#{row['warm_from']} ({row['warm_k1']:g}, {row['warm_k2']:g})"
        )
        colour = "green" if row["found_good"] else "red"
        view.add_row(
            *(f"{row[name]:g}" for name in features),
            f"{row['r_o']:g}",
            warm,
            f"{row['k1']:g}",
            f"{row['k2']:g}",
            f"{row['score']:.4f}",
            f"[{colour}]{row['outcome']}[/]",
            str(row["simulations"]),
        )
    console.print(view)
    console.print(
        f"{payload['searches']} searches ({payload['points']} scenario points × "
        f"{payload['radii']} radii), {payload['strategy']}, warm start {payload['warm_start']}: "
        f"{payload['simulations']} simulations ({payload['new_runs']} new) against "
        f"{payload['grid_runs']} runs of the brute-force grid ({payload['points']} × "
        f"{payload['radii']} × {payload['gain_pairs']} gain pairs"
        + (
            f" × (1 nominal + {payload['samples']} sampled plants of seed {payload['seed']})"
            if payload["score"] == "robust"
            else ""
        )
        + f"): {100 * payload['fraction']:.1f} %"
        + ("; ranked by the robust score" if payload["score"] == "robust" else "")
    )
    if payload["not_good"]:
        console.print(f"[yellow]no good run found at: {'; '.join(payload['not_good'])}[/]")
    if payload["out"] is None:
        console.print("no search found a good run: no training table written")
    else:
        console.print(
            f"training table ({payload['rows']} rows, top {payload['top_k']} per search; "
            f"columns {', '.join(payload['columns'])}) written to {payload['out']}"
        )
