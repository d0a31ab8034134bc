"""``cbfsweep search``: a guided search of the best gains of one radius (or of every radius)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from ..core.cbf import AUTO
from ..core.config import RunSpec, load_scenario
from ..exceptions import ConfigError
from ..pipeline.sweep import check_specs
from ..results.store import Store
from ..search import DEFAULT_BUDGET, History, Step
from ..search.modes import (
    ORACLE_RULE,
    AllRadiiAnswer,
    RadiusAnswer,
    SearchSettings,
    search_oracle,
    search_simulated,
    write_training_table,
)
from .common import (
    EXIT_NOT_GOOD,
    MAX_COUNT,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    print_json,
    status,
    strict_float,
)
from .options import DbOption, JsonOption, VerboseOption
from .search_setup import (
    MAX_ORACLE_BUDGET,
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
    ScenarioHashOption,
    ScenarioOption,
    SearchSeedOption,
    SearchStrategyOption,
    SolverOption,
    UncertaintyOption,
    open_oracle,
    quiet_optuna,
    robust_search_of,
    search_settings,
)

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


SearchROOption = Annotated[
    float | None, typer.Option("--r-o", parser=strict_float, help="Obstacle radius [m], > 0.")
]
SearchAllRadiiOption = Annotated[
    bool, typer.Option("--all-radii", help="Search every r_o of the grid; write the table.")
]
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


def _describe(payload: dict[str, Any]) -> str:
    """The lines of one radius's search: its answer, its own score and, in oracle mode, the
    answer and the grid's best on the grid's one scale (docs/search.md)."""
    robust = payload["score_kind"] == "robust"
    if payload["found_good"]:
        found = f"best κ1 = {payload['k1']:g}, κ2 = {payload['k2']:g} ({payload['outcome']})"
    elif robust:
        found = (
            "no robust-good pair found: every pair of the search had an unsafe sample or a "
            f"nominal run that is not good (top of its ranking: κ1 = {payload['k1']:g}, "
            f"κ2 = {payload['k2']:g}, nominal {payload['outcome']})"
        )
    else:
        found = (
            "no good run found: every run of the search collided, stalled or failed (top of "
            f"its ranking: κ1 = {payload['k1']:g}, κ2 = {payload['k2']:g}, {payload['outcome']})"
        )
    spent = (
        f"{payload['simulations']} simulations ({payload['pairs']} gain pairs × "
        f"(1 nominal + {payload['samples']} sampled plants of seed {payload['seed']}), "
        if robust
        else f"{payload['simulations']} simulations ("
    )
    text = (
        f"r_o = {payload['r_o']:g} m, {payload['strategy']}: {found} after {spent}"
        f"{payload['new_runs']} new, {payload['proposals']} proposals); "
        f"stopped: {payload['stop_reason']}"
    )
    if payload["found_good"]:
        kind = "robust score" if robust else "search score"
        text += (
            f"\n  {kind} {payload['score']:.4f}: scored among the search's own "
            f"{'pairs over their samples' if robust else 'runs'} "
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
    robust: RobustOption = False,
    samples: SamplesOption = None,
    uncertainty: UncertaintyOption = None,
    alpha: AlphaOption = None,
    margin: MarginOption = None,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Search the best (κ1, κ2) of one obstacle radius (or of each with --all-radii).

    Every simulated proposal is an ordinary run of the database (same run id as a grid run with the same gains); with --oracle, proposals are answered from the grid in the database. With --robust, each proposal also runs on --samples N sampled plants (drawn with --seed) and the search ranks by the robust score.
    """  # noqa: E501
    configure_logging(verbose)
    if strategy in ("tpe", "cmaes"):
        quiet_optuna(verbose)
    with cli_errors():
        settings = search_settings(strategy, budget, seed, effort, gamma, i, j, ratio)
        out = _check_where(r_o, all_radii, out, top_k, strategy)
        if oracle_mode and budget is not None and budget > MAX_ORACLE_BUDGET:
            raise ConfigError(
                f"--oracle --budget is at most {MAX_ORACLE_BUDGET} (an oracle search's cost "
                f"grows with the square of its budget), got {budget}"
            )
        given = RobustOptions(robust, samples, uncertainty, alpha, margin)
        robust_search = robust_search_of(given, seed, effort, scenario)
        settings = dataclasses.replace(settings, robust=robust_search)
        if robust_search is not None and oracle_mode:
            raise ConfigError("--robust simulates the sampled plants: not with --oracle")
        if oracle_mode:
            opened, oracle = open_oracle(db, scenario, scenario_key, solver)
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


def _check_where(
    r_o: float | None, all_radii: bool, out: Path | None, top_k: int, strategy: str
) -> Path | None:
    """The radius options checked, and the training table's path of --all-radii (else None)."""
    if all_radii == (r_o is not None):
        raise ConfigError("give exactly one of --r-o R and --all-radii")
    if r_o is not None and not r_o > 0:
        raise ConfigError(f"--r-o must be a positive radius [m], got {r_o:g}")
    if not all_radii and out is not None:
        raise ConfigError("--out writes the training table of --all-radii")
    if not all_radii:
        return None
    if isinstance(top_k, bool) or top_k < 1:
        raise ConfigError(f"--top-k must be a positive integer, got {top_k}")
    out = out or Path("data") / f"search_{strategy}_top{top_k}.csv"
    check_output_path(out, (".csv", ".parquet"), option="--out")
    return out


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
    specs = [RunSpec(r, 1.0, 1.0) for r in radii]
    check_specs(chosen_scenario, solver or AUTO, specs)
    robust = settings.robust
    if robust is not None:  # every sampled plant too, before anything is written
        for index, (sampled, _) in enumerate(robust.samples.tags(chosen_scenario)):
            try:
                check_specs(sampled, solver or AUTO, specs)
            except ConfigError as exc:
                raise exc.prefixed(f"sample {index} of seed {robust.samples.seed}: ") from None
    with Store.create_or_open(db) as store:
        if quiet:
            return search_simulated(store, chosen_scenario, solver or AUTO, radii, settings)
        with status("search") as line:

            def progress(radius: float) -> Callable[[Step, History], None]:
                def update(step: Step, history: History) -> None:
                    run = step.run
                    line.update(
                        f"r_o = {radius:g} m: {settings.strategy}, {history.simulations} "
                        f"{'gain pairs' if robust else 'simulations'}; last κ1 = {run.k1:g}, "
                        f"κ2 = {run.k2:g} {run.status}"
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
