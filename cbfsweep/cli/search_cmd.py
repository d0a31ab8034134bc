"""``cbfsweep search`` and ``cbfsweep compare-search``: guided gain searches and their benchmark."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ..core.cbf import AUTO
from ..core.config import RunSpec, Scenario, load_scenario, read_toml, scenario_hash
from ..exceptions import ConfigError
from ..pipeline.grids import Grid
from ..pipeline.sweep import check_specs
from ..results.store import Store
from ..search import (
    DEFAULT_BUDGET,
    STRATEGIES,
    History,
    Step,
    check_budget,
    make_strategy,
)
from ..search.build_dataset import BuildProgress, BuiltDataset, FamilySearch
from ..search.compare import (
    SUMMARY_COLUMNS,
    TUNE_GAMMAS,
    context_markdown,
    markdown_table,
    summary_cells,
)
from ..search.greedy import GreedyParams
from ..search.modes import (
    ORACLE_RULE,
    AllRadiiAnswer,
    Comparison,
    RadiusAnswer,
    SearchSettings,
    Tuning,
    compare_strategies,
    search_oracle,
    search_simulated,
    write_training_table,
)
from ..search.modes import tune as tune_search
from ..search.oracle import GridOracle
from .common import (
    EXIT_NOT_GOOD,
    MAX_COUNT,
    MAX_SEED,
    ProgressLines,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    err_console,
    print_json,
    status,
    strict_float,
    write_atomically,
)
from .options import DbOption, JsonOption, VerboseOption

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()

GammaOption = Annotated[
    float | None,
    typer.Option(
        "--gamma", parser=strict_float, help="Algorithm 1: gain step γ = s1 = s2 (default 10)."
    ),
]
IOption = Annotated[
    int | None,
    typer.Option(
        "--i",
        max=MAX_COUNT,
        help="Algorithm 1: consecutive decreases within κ1 → next κ1 (default 1).",
    ),
]
JOption = Annotated[
    int | None,
    typer.Option(
        "--j",
        max=MAX_COUNT,
        help="Algorithm 1: consecutive decreases across κ1 → stop (default 1).",
    ),
]
RatioOption = Annotated[
    float | None,
    typer.Option(
        "--ratio", parser=strict_float, help="Algorithm 1: κ2 ≥ ratio·κ1 → next κ1 (default 1.3)."
    ),
]
EffortOption = Annotated[
    str, typer.Option("--effort", help="Effort of the score: ctrl_effort or ctrl_effort_dyn.")
]
ScenarioOption = Annotated[
    Path | None,
    typer.Option("--scenario", help="TOML file whose [scenario] overrides defaults."),
]
ScenarioHashOption = Annotated[
    str | None,
    typer.Option("--scenario-hash", help="Oracle: the scenario when the database holds several."),
]
SolverOption = Annotated[
    str | None,
    typer.Option("--solver", help="QP path (default auto; oracle: the database's only one)."),
]


SearchROOption = Annotated[
    float | None, typer.Option("--r-o", parser=strict_float, help="Obstacle radius [m], > 0.")
]
SearchAllRadiiOption = Annotated[
    bool, typer.Option("--all-radii", help="Search every r_o of the grid; write the table.")
]
SearchStrategyOption = Annotated[
    str, typer.Option("--strategy", help="greedy (Algorithm 1), random, tpe or cmaes.")
]
#: Largest --budget of an oracle search (search --oracle, compare-search): its cost grows
#: with the square of the budget (about 13 s for random at 4000 proposals on one radius).
MAX_ORACLE_BUDGET = 5_000
SearchBudgetOption = Annotated[
    int | None,
    typer.Option(
        "--budget",
        max=MAX_COUNT,
        help=f"Most simulations (greedy: none; others: {DEFAULT_BUDGET} by default).",
    ),
]
SearchOracleModeOption = Annotated[
    bool, typer.Option("--oracle", help="Answer from the database's grid, do not simulate.")
]
SearchSeedOption = Annotated[
    int, typer.Option("--seed", max=MAX_SEED, help="Seed of random, tpe and cmaes.")
]
SearchGridOption = Annotated[
    str, typer.Option("--grid", help="--all-radii without --oracle: radii of this grid.")
]
SearchOutOption = Annotated[
    Path | None,
    typer.Option("--out", help="--all-radii: training table (.csv/.parquet)."),
]
SearchTopKOption = Annotated[
    int, typer.Option("--top-k", max=MAX_COUNT, help="--all-radii: runs kept per r_o.")
]
CompareSeedsOption = Annotated[
    int, typer.Option("--seeds", max=MAX_COUNT, help="Seeds per stochastic strategy.")
]
CompareBudgetOption = Annotated[
    int,
    typer.Option(
        "--budget", max=MAX_ORACLE_BUDGET, help="Simulations allowed to random, tpe and cmaes."
    ),
]
CompareStrategiesOption = Annotated[
    str, typer.Option("--strategies", help="Comma-separated strategies to compare.")
]
CompareOutDirOption = Annotated[
    Path, typer.Option("--out-dir", help="Folder of search_compare.png and .csv.")
]
CompareMarkdownOption = Annotated[
    bool, typer.Option("--markdown", help="Print the table as Markdown.")
]
CompareTuneOption = Annotated[
    bool,
    typer.Option(
        "--tune-greedy",
        help="Instead: Algorithm 1 for every tried (γ, i, j) on every r_o, best first.",
    ),
]


def _quiet_optuna(verbose: bool) -> None:
    """Optuna logs every trial at INFO on its own handler; keep it to warnings.

    Only called when an Optuna strategy will run (importing optuna takes about a second).
    """
    try:
        import optuna
    except ImportError:
        return
    optuna.logging.set_verbosity(logging.DEBUG if verbose else logging.WARNING)


def _settings(
    strategy: str,
    budget: int | None,
    seed: int,
    effort: str,
    gamma: float | None,
    i: int | None,
    j: int | None,
    ratio: float | None,
) -> SearchSettings:
    """The search settings of the options, checked before any work."""
    if strategy not in STRATEGIES:
        raise ConfigError(f"unknown strategy {strategy!r}; available: {', '.join(STRATEGIES)}")
    options = (("--gamma", gamma), ("--i", i), ("--j", j), ("--ratio", ratio))
    given = [name for name, value in options if value is not None]
    if strategy != "greedy" and given:
        raise ConfigError(f"{', '.join(given)}: Algorithm 1 options, for --strategy greedy only")
    make_strategy(strategy, seed=seed, params=GreedyParams.from_options(gamma, i, j, ratio))
    check_budget(budget)
    if budget is None and strategy != "greedy":
        budget = DEFAULT_BUDGET
    History(effort)  # validates the effort
    return SearchSettings(
        strategy, budget, seed, effort, {"gamma": gamma, "i": i, "j": j, "ratio": ratio}
    )


def _open_oracle(
    db: Path, scenario: Path | None, scenario_key: str | None, solver: str | None
) -> tuple[Store, GridOracle]:
    if scenario_key is None and scenario is not None:
        scenario_key = scenario_hash(load_scenario(scenario))
    store = Store.open(db, read_only=True)
    try:
        return store, GridOracle.from_store(store, scenario_key, solver)
    except BaseException:
        store.close()
        raise


def _describe(payload: dict[str, Any]) -> str:
    """The lines of one radius's search: its answer, its own score and, in oracle mode, the
    answer and the grid's best on the grid's one scale (docs/search.md)."""
    if payload["found_good"]:
        found = f"best κ1 = {payload['k1']:g}, κ2 = {payload['k2']:g} ({payload['outcome']})"
    else:
        found = (
            "no good run found: every run of the search collided, stalled or failed (top of "
            f"its ranking: κ1 = {payload['k1']:g}, κ2 = {payload['k2']:g}, {payload['outcome']})"
        )
    text = (
        f"r_o = {payload['r_o']:g} m, {payload['strategy']}: {found}"
        f" after {payload['simulations']} simulations "
        f"({payload['new_runs']} new, {payload['proposals']} proposals); "
        f"stopped: {payload['stop_reason']}"
    )
    if payload["found_good"]:
        text += (
            f"\n  search score {payload['score']:.4f}: scored among the search's own runs "
            "(1 = the least effort and the closest tracking of what it saw)"
            + ("; not comparable with a grid score" if payload["oracle"] else "")
        )
    if payload["oracle"]:
        text += "\n  " + _on_the_grid(payload)
    return text


def _on_the_grid(payload: dict[str, Any]) -> str:
    """Oracle mode: the search's answer and the grid's best, both scored among every grid run
    of the radius, and how they compare (the share of the best, and the regret)."""
    scale = f"scored among the {payload['grid_runs']} grid runs of r_o = {payload['r_o']:g} m"
    grid_score, grid_best = payload["grid_score"], payload["grid_best"]
    if payload["regret"] is None:  # measure gives none when no grid run is good
        return f"grid score: no grid run is good ({scale}), so there is no grid best"
    return (
        f"grid score {grid_score:.4f} against the grid best {grid_best:.4f}, "
        f"{grid_score / grid_best:.1%} of it (regret {payload['regret']:.1%}); both {scale}"
    )


@app.command()
def search(
    db: DbOption,
    r_o: SearchROOption = None,
    all_radii: SearchAllRadiiOption = False,
    strategy: SearchStrategyOption = "greedy",
    budget: SearchBudgetOption = None,
    oracle_mode: SearchOracleModeOption = False,
    seed: SearchSeedOption = 0,
    gamma: GammaOption = None,
    i: IOption = None,
    j: JOption = None,
    ratio: RatioOption = None,
    effort: EffortOption = "ctrl_effort",
    grid: SearchGridOption = "paper",
    out: SearchOutOption = None,
    top_k: SearchTopKOption = 5,
    scenario: ScenarioOption = None,
    scenario_key: ScenarioHashOption = None,
    solver: SolverOption = None,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Search the best (κ1, κ2) of one obstacle radius (or of each with --all-radii).

    Every simulated proposal is an ordinary run of the database (same run id as a grid run with the same gains); with --oracle, proposals are answered from the grid in the database.
    """  # noqa: E501
    configure_logging(verbose)
    if strategy in ("tpe", "cmaes"):
        _quiet_optuna(verbose)
    with cli_errors():
        settings = _settings(strategy, budget, seed, effort, gamma, i, j, ratio)
        if all_radii == (r_o is not None):
            raise ConfigError("give exactly one of --r-o R and --all-radii")
        if r_o is not None and not r_o > 0:
            raise ConfigError(f"--r-o must be a positive radius [m], got {r_o:g}")
        if not all_radii and out is not None:
            raise ConfigError("--out writes the training table of --all-radii")
        if all_radii:
            if isinstance(top_k, bool) or top_k < 1:
                raise ConfigError(f"--top-k must be a positive integer, got {top_k}")
            out = out or Path("data") / f"search_{strategy}_top{top_k}.csv"
            check_output_path(out, (".csv", ".parquet"), option="--out")
        if oracle_mode and budget is not None and budget > MAX_ORACLE_BUDGET:
            raise ConfigError(
                f"--oracle --budget is at most {MAX_ORACLE_BUDGET} (an oracle search's cost "
                f"grows with the square of its budget), got {budget}"
            )
        if oracle_mode:
            opened, oracle = _open_oracle(db, scenario, scenario_key, solver)
            opened.close()  # the oracle holds the grid in memory
            radii = list(oracle.radii) if all_radii else [float(r_o)]  # type: ignore[arg-type]
            for radius in radii:
                oracle.grid_points(radius)  # refuses a radius the sweep lacks, up front
            answers = search_oracle(oracle, radii, settings)
        else:
            answers = _simulate(db, grid, all_radii, r_o, scenario, solver, settings, json_out)
        if all_radii:
            assert out is not None
            result = write_training_table(answers, settings, top_k, out, oracle_mode)
    if all_radii:
        _print_all_radii(result, json_out, db, top_k)
    else:
        _print_one(answers[0], json_out, db)
    found_good = result.found_good if all_radii else answers[0].found_good
    if not found_good:
        raise typer.Exit(EXIT_NOT_GOOD)


def _simulate(
    db: Path,
    grid: str,
    all_radii: bool,
    r_o: float | None,
    scenario: Path | None,
    solver: str | None,
    settings: SearchSettings,
    quiet: bool,
) -> list[RadiusAnswer]:
    from ..pipeline.grids import BUILTIN

    if all_radii and grid not in BUILTIN:
        raise ConfigError(f"unknown grid {grid!r}; available: {', '.join(BUILTIN)}")
    radii = list(BUILTIN[grid].radii) if all_radii else [float(r_o)]  # type: ignore[arg-type]
    chosen_scenario = load_scenario(scenario)
    # every radius, the solver and the robot, before the database is opened for writing
    check_specs(chosen_scenario, solver or AUTO, [RunSpec(r, 1.0, 1.0) for r in radii])
    with Store.create_or_open(db) as store:
        if quiet:
            return search_simulated(store, chosen_scenario, solver or AUTO, radii, settings)
        with status("search") as line:

            def progress(radius: float) -> Callable[[Step, History], None]:
                def update(step: Step, history: History) -> None:
                    run = step.run
                    line.update(
                        f"r_o = {radius:g} m: {settings.strategy}, {history.simulations} "
                        f"simulations; last κ1 = {run.k1:g}, κ2 = {run.k2:g} {run.status}"
                    )

                line.update(f"r_o = {radius:g} m: {settings.strategy} search")
                return update

            return search_simulated(
                store, chosen_scenario, solver or AUTO, radii, settings, progress
            )


def _print_one(answer: RadiusAnswer, json_out: bool, db: Path) -> None:
    payload = answer.as_dict()
    if json_out:
        print_json(payload)
        return
    console.print(_describe(payload))
    if payload["oracle"]:
        console.print(f"  oracle mode: {ORACLE_RULE} ({db})")


def _print_all_radii(result: AllRadiiAnswer, json_out: bool, db: Path, top_k: int) -> None:
    if json_out:
        print_json(result.as_dict())
        return
    for answer in result.radii:
        console.print(_describe(answer.as_dict()))
    if result.oracle:
        console.print(f"oracle mode: {ORACLE_RULE} ({db})")
    if result.out is None:
        console.print(
            f"no radius has a good run: no training table written; {result.simulations} simulations"
        )
        return
    console.print(
        f"training table ({len(result.table)} rows, top {top_k} per r_o of the search's own runs) "
        f"written to {result.out}; {result.simulations} simulations in all"
    )


@app.command("compare-search")
def compare_search(
    db: DbOption,
    seeds: CompareSeedsOption = 5,
    budget: CompareBudgetOption = DEFAULT_BUDGET,
    strategies: CompareStrategiesOption = ",".join(STRATEGIES),
    out_dir: CompareOutDirOption = Path("results/search"),
    gamma: GammaOption = None,
    i: IOption = None,
    j: JOption = None,
    ratio: RatioOption = None,
    effort: EffortOption = "ctrl_effort",
    scenario: ScenarioOption = None,
    scenario_key: ScenarioHashOption = None,
    solver: SolverOption = None,
    markdown: CompareMarkdownOption = False,
    tune: CompareTuneOption = False,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Benchmark the strategies on a full sweep in oracle mode: regret and simulations per r_o.

    The grid's best score of each r_o is scored over all grid runs of that r_o; a strategy's answer is scored on the same scale (its grid score), so regrets are comparable.
    """  # noqa: E501
    configure_logging(verbose)
    _quiet_optuna(verbose)
    with cli_errors():
        names = _strategy_names(strategies)
        settings = _settings("greedy", budget, 0, effort, gamma, i, j, ratio)
        if not tune:
            check_output_path(out_dir / "search_compare.png", (".png",), option="--out-dir")
            check_output_path(out_dir / "search_compare.csv", (".csv",), option="--out-dir")
        store, oracle = _open_oracle(db, scenario, scenario_key, solver)
        store.close()
        if tune:
            with status(f"tuning Algorithm 1 on {len(oracle.radii)} radii"):
                tuning = tune_search(oracle, settings.params.ratio, effort)
        else:
            quiet = json_out or markdown
            with contextlib.nullcontext() if quiet else status("comparing") as line:
                comparison = compare_strategies(
                    oracle,
                    names,
                    seeds=seeds,
                    budget=budget,
                    effort=effort,
                    params=settings.params,
                    progress=None if line is None else line.update,
                )
            plot, csv = _write_comparison(comparison, out_dir)
    if tune:
        _print_tuning(tuning, json_out)
    elif json_out:
        print_json(comparison.as_dict(plot, csv))
    elif markdown:
        _print_comparison_markdown(comparison)
    else:
        _print_comparison(comparison, db, plot, csv)


def _strategy_names(strategies: str) -> list[str]:
    names = [s.strip() for s in strategies.split(",") if s.strip()]
    if not names:
        raise ConfigError("--strategies is empty")
    for name in names:
        if name not in STRATEGIES:
            raise ConfigError(f"unknown strategy {name!r}; available: {', '.join(STRATEGIES)}")
    return names


def _write_comparison(comparison: Comparison, out_dir: Path) -> tuple[Path, Path]:
    """The figure and the per-search rows of ``compare-search``, each written atomically."""
    from ..render.search_figures import plot_curves  # matplotlib: only when drawing

    plot = write_atomically(
        out_dir / "search_compare.png",
        lambda path: plot_curves(comparison.trials, path),
        option="--out-dir",
    )
    rows = comparison.trials_frame()
    csv = write_atomically(
        out_dir / "search_compare.csv",
        lambda path: rows.to_csv(path, index=False),
        option="--out-dir",
    )
    return plot, csv


def _print_comparison_markdown(comparison: Comparison) -> None:
    typer.echo(markdown_table(comparison.summary))
    typer.echo("")
    typer.echo(context_markdown(comparison.grid))
    if comparison.greedy_goal:
        typer.echo("")
        typer.echo(comparison.greedy_goal)


def _print_comparison(comparison: Comparison, db: Path, plot: Path, csv: Path) -> None:
    table = Table(show_header=True, header_style="bold")
    for column in SUMMARY_COLUMNS:
        table.add_column(column, justify="left" if column == "strategy" else "right")
    for cells in summary_cells(comparison.summary):
        table.add_row(*cells)
    console.print(table)
    sizes = comparison.grid_runs_per_r_o
    console.print(
        f"oracle mode on {db} ({', '.join(f'{r:g}: {n}' for r, n in sizes.items())} grid runs "
        f"per r_o): {ORACLE_RULE}. Regret = 1 − grid score of the answer / grid best."
    )
    if comparison.greedy_goal:
        console.print(comparison.greedy_goal)
    console.print(f"plot: {plot}; per-search rows: {csv}")


def _print_tuning(tuning: Tuning, json_out: bool) -> None:
    if json_out:
        print_json(tuning.as_dict())
        return
    ratio, n = tuning.ratio, tuning.radii
    lines = [
        f"Algorithm 1 tried with γ ∈ {{{', '.join(f'{g:g}' for g in TUNE_GAMMAS)}}}, "
        f"i, j ∈ {{1, 2, 3}}, ratio {ratio:g}: radii passed = stopped within {DEFAULT_BUDGET} "
        "simulations with regret ≤ 5 %.",
        "",
        "| γ | i | j | radii passed | sims mean | sims max | regret mean | regret max |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in tuning.summary.to_dict("records"):
        lines.append(
            f"| {float(row['gamma']):g} | {int(row['i'])} | {int(row['j'])} "
            f"| {int(row['passed'])}/{n} | {float(row['sims_mean']):.1f} "
            f"| {int(row['sims_max'])} | {100 * float(row['regret_mean']):.1f} % "
            f"| {100 * float(row['regret_max']):.1f} % |"
        )
    lines += [
        "",
        "Leave-one-radius-out: (γ, i, j) chosen on the other radii, applied to the held-out one.",
        "",
        "| held-out r_o | γ | i | j | simulations | regret | passed |",
        "|---:|---:|---:|---:|---:|---:|---|",
    ]
    for row in tuning.held_out.to_dict("records"):
        lines.append(
            f"| {float(row['r_o']):g} | {float(row['gamma']):g} | {int(row['i'])} "
            f"| {int(row['j'])} | {int(row['simulations'])} | {100 * float(row['regret']):.1f} % "
            f"| {'yes' if row['passed'] else 'no'} |"
        )
    typer.echo("\n".join(lines))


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
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Build a family's training table by search: one real search per (scenario point × r_o).

    Every simulation is an ordinary run of --db (rerun to resume: finished searches are read back, not simulated); the table has dataset's columns plus the family's features and scenario_hash; the cost is reported against the brute-force grid.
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
        _quiet_optuna(verbose)
    with cli_errors():
        settings = _settings(strategy, budget, seed, effort, gamma, i, j, ratio)
        check_warm_start(warm_start)
        if isinstance(top_k, bool) or top_k < 1:
            raise ConfigError(f"--top-k must be a positive integer, got {top_k}")
        check_output_path(out, FORMATS, option="--out")
        grid, base = _family_grid(family)
        search_space_of(grid)
        searches = family_searches(grid, base)
        resolved = solver
        for point in {s.scenario_hash: s.point for s in searches}.values():
            try:
                resolved = check_specs(
                    point.scenario, solver, [RunSpec(r, 1.0, 1.0) for r in grid.radii]
                )
            except ConfigError as exc:  # ScenarioError too: say which point
                where = ", ".join(f"{name} = {value:g}" for name, value in point.features.items())
                raise exc.prefixed(f"grid {grid.name}: scenario point ({where}): ") from None
        with Store.create_or_open(db) as store:
            if json_out:
                built = build_family_dataset(
                    store, grid, searches, settings, resolved, top_k=top_k, warm_start=warm_start
                )
            else:
                built = _build_with_progress(
                    store, grid, searches, settings, resolved, top_k, warm_start
                )
        if len(built.table):
            write_dataset(built.table, out)
            built = dataclasses.replace(built, out=out)
    _print_built(built, json_out)
    if built.out is None:
        raise typer.Exit(EXIT_NOT_GOOD)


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
    top_k: int,
    warm_start: str,
) -> BuiltDataset:
    """``build-dataset``'s searches with a rich bar on a terminal, plain lines elsewhere."""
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
            top_k=top_k,
            warm_start=warm_start,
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
        f"{payload['radii']} × {payload['gain_pairs']} gain pairs): "
        f"{100 * payload['fraction']:.1f} %"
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
