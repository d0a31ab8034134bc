"""``cbfsweep search`` and ``cbfsweep compare-search``: guided gain searches and their benchmark."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ..cbf import AUTO
from ..config import RunSpec, load_scenario, scenario_hash
from ..exceptions import ConfigError
from ..search import (
    DEFAULT_BUDGET,
    STRATEGIES,
    Evaluator,
    History,
    SearchResult,
    Step,
    check_budget,
    make_strategy,
    run_search,
    training_table,
)
from ..search.oracle import GridOracle
from ..store import Store
from ..sweep import check_specs
from . import app
from .common import (
    EXIT_NOT_GOOD,
    MAX_COUNT,
    MAX_SEED,
    DbOption,
    JsonOption,
    VerboseOption,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    err_console,
    print_json,
    strict_float,
    write_atomically,
)

ORACLE_RULE = "each proposal is answered by the grid run of the same r_o nearest in log-κ space"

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
    typer.Option("--scenario", help="TOML file whose \\[scenario] overrides defaults."),
]
ScenarioHashOption = Annotated[
    str | None,
    typer.Option("--scenario-hash", help="Oracle: the scenario when the database holds several."),
]
SolverOption = Annotated[
    str | None,
    typer.Option("--solver", help="QP path (default auto; oracle: the database's only one)."),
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


def _check_strategy_options(
    strategy: str,
    gamma: float | None,
    i: int | None,
    j: int | None,
    ratio: float | None,
    seed: int = 0,
) -> None:
    if strategy not in STRATEGIES:
        raise ConfigError(f"unknown strategy {strategy!r}; available: {', '.join(STRATEGIES)}")
    options = (("--gamma", gamma), ("--i", i), ("--j", j), ("--ratio", ratio))
    given = [name for name, value in options if value is not None]
    if strategy != "greedy" and given:
        raise ConfigError(f"{', '.join(given)}: Algorithm 1 options, for --strategy greedy only")
    make_strategy(strategy, seed=seed, gamma=gamma, i=i, j=j, ratio=ratio)  # before any work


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


def _payload(result: SearchResult, oracle: GridOracle | None, effort: str) -> dict[str, Any]:
    payload: dict[str, Any] = {
        "r_o": result.r_o,
        "strategy": result.strategy,
        "k1": result.best.k1,
        "k2": result.best.k2,
        "score": result.best.score,
        "simulations": result.simulations,
        "new_runs": result.new_runs,
        "proposals": result.proposals,
        "run_id": result.best.run_id,
        "outcome": result.outcome,
        "found_good": result.found_good,
        "stop_reason": result.stop_reason,
        "oracle": oracle is not None,
    }
    if oracle is not None:
        grid = oracle.grid_scores(result.r_o, effort)
        best = float(grid.max())
        found = float(grid[result.best.run_id])
        payload.update(
            {
                "oracle_rule": ORACLE_RULE,
                "grid_runs": len(grid),
                "grid_score": found,
                "grid_best": best,
                "regret": 1.0 - found / best if best > 0 else None,
            }
        )
    return payload


def _describe(payload: dict[str, Any]) -> str:
    if payload["found_good"]:
        found = (
            f"best κ1 = {payload['k1']:g}, κ2 = {payload['k2']:g} (score "
            f"{payload['score']:.4f} among its runs, {payload['outcome']})"
        )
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
    if payload["oracle"]:
        regret = payload["regret"]
        text += (
            f"\n  on the grid's scale: score {payload['grid_score']:.4f}, grid best "
            f"{payload['grid_best']:.4f}"
            + (f", regret {100 * regret:.1f} %" if regret is not None else "")
        )
    return text


@app.command()
def search(
    db: DbOption,
    r_o: Annotated[
        float | None, typer.Option("--r-o", parser=strict_float, help="Obstacle radius \\[m], > 0.")
    ] = None,
    all_radii: Annotated[
        bool, typer.Option("--all-radii", help="Search every r_o of the grid; write the table.")
    ] = False,
    strategy: Annotated[
        str, typer.Option("--strategy", help="greedy (Algorithm 1), random, tpe or cmaes.")
    ] = "greedy",
    budget: Annotated[
        int | None,
        typer.Option(
            "--budget",
            max=MAX_COUNT,
            help=f"Most simulations (greedy: none; others: {DEFAULT_BUDGET} by default).",
        ),
    ] = None,
    oracle_mode: Annotated[
        bool, typer.Option("--oracle", help="Answer from the database's grid, do not simulate.")
    ] = False,
    seed: Annotated[
        int, typer.Option("--seed", max=MAX_SEED, help="Seed of random, tpe and cmaes.")
    ] = 0,
    gamma: GammaOption = None,
    i: IOption = None,
    j: JOption = None,
    ratio: RatioOption = None,
    effort: EffortOption = "ctrl_effort",
    grid: Annotated[
        str, typer.Option("--grid", help="--all-radii without --oracle: radii of this grid.")
    ] = "paper",
    out: Annotated[
        Path | None,
        typer.Option("--out", help="--all-radii: training table (.csv/.parquet)."),
    ] = None,
    top_k: Annotated[
        int, typer.Option("--top-k", max=MAX_COUNT, help="--all-radii: runs kept per r_o.")
    ] = 5,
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
        _check_strategy_options(strategy, gamma, i, j, ratio, seed)
        check_budget(budget)
        if budget is None and strategy != "greedy":
            budget = DEFAULT_BUDGET
        History(effort)  # validates the effort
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
        settings = {"budget": budget, "seed": seed, "gamma": gamma, "i": i, "j": j, "ratio": ratio}
        oracle: GridOracle | None = None
        store: Store | None = None
        if oracle_mode:
            opened, oracle = _open_oracle(db, scenario, scenario_key, solver)
            opened.close()  # the oracle holds the grid in memory
            radii = list(oracle.radii) if all_radii else [float(r_o)]  # type: ignore[arg-type]
            for radius in radii:
                oracle.grid_points(radius)  # refuses a radius the sweep lacks, up front
        else:
            from ..grids import BUILTIN

            if all_radii and grid not in BUILTIN:
                raise ConfigError(f"unknown grid {grid!r}; available: {', '.join(BUILTIN)}")
            radii = list(BUILTIN[grid].radii) if all_radii else [float(r_o)]  # type: ignore[arg-type]
            chosen_scenario = load_scenario(scenario)
            # every radius, the solver and the robot, before the database is opened for writing
            check_specs(chosen_scenario, solver or AUTO, [RunSpec(r, 1.0, 1.0) for r in radii])
            store = Store.create_or_open(db)
        try:
            results = []
            for radius in radii:
                if oracle is not None:
                    results.append(
                        run_search(
                            make_strategy(strategy, seed=seed, gamma=gamma, i=i, j=j, ratio=ratio),
                            oracle,
                            radius,
                            budget=budget,
                            effort=effort,
                        )
                    )
                    continue
                from ..search.evaluate import SimulationEvaluator

                assert store is not None
                simulation = SimulationEvaluator(
                    store, chosen_scenario, solver or AUTO, strategy=strategy, settings=settings
                )
                results.append(
                    _simulate_search(
                        strategy,
                        simulation,
                        radius,
                        budget,
                        effort,
                        seed,
                        gamma,
                        i,
                        j,
                        ratio,
                        quiet=json_out,
                    )
                )
                simulation.close()  # marks the search's sweep finished (not after Ctrl-C)
        finally:
            if store is not None:
                store.close()
        payloads = [_payload(r, oracle, effort) for r in results]
        table = None
        if all_radii:
            from ..dataset import write_dataset

            assert out is not None
            table = training_table(results, top_k)
            if len(table):
                write_dataset(table, out)
            else:  # no radius has a good run: nothing to train on, and exit code 1 below
                out = None
    _print_search(payloads, all_radii, json_out, oracle_mode, db, strategy, out, top_k, table)
    if not all(p["found_good"] for p in payloads):
        raise typer.Exit(EXIT_NOT_GOOD)


def _print_search(
    payloads: list[dict[str, Any]],
    all_radii: bool,
    json_out: bool,
    oracle_mode: bool,
    db: Path,
    strategy: str,
    out: Path | None,
    top_k: int,
    table: Any,
) -> None:
    if not all_radii:
        if json_out:
            print_json(payloads[0])
        else:
            console.print(_describe(payloads[0]))
            if oracle_mode:
                console.print(f"  oracle mode: {ORACLE_RULE} ({db})")
        return
    if json_out:
        print_json(
            {
                "strategy": strategy,
                "oracle": oracle_mode,
                "out": None if out is None else str(out),
                "simulations": sum(p["simulations"] for p in payloads),
                "radii": payloads,
            }
        )
        return
    for payload in payloads:
        console.print(_describe(payload))
    if oracle_mode:
        console.print(f"oracle mode: {ORACLE_RULE} ({db})")
    simulations = sum(p["simulations"] for p in payloads)
    if out is None:
        console.print(
            f"no radius has a good run: no training table written; {simulations} simulations"
        )
        return
    console.print(
        f"training table ({len(table)} rows, top {top_k} per r_o of the search's own runs) "
        f"written to {out}; {simulations} simulations in all"
    )


def _simulate_search(
    strategy: str,
    evaluator: Evaluator,
    r_o: float,
    budget: int | None,
    effort: str,
    seed: int,
    gamma: float | None,
    i: int | None,
    j: int | None,
    ratio: float | None,
    *,
    quiet: bool,
) -> SearchResult:
    chosen = make_strategy(strategy, seed=seed, gamma=gamma, i=i, j=j, ratio=ratio)
    if quiet:
        return run_search(chosen, evaluator, r_o, budget=budget, effort=effort)
    with err_console.status(f"r_o = {r_o:g} m: {strategy} search") as status:

        def progress(step: Step, history: History) -> None:
            run = step.run
            status.update(
                f"r_o = {r_o:g} m: {strategy}, {history.simulations} simulations; last "
                f"κ1 = {run.k1:g}, κ2 = {run.k2:g} {run.status}"
            )

        return run_search(chosen, evaluator, r_o, budget=budget, effort=effort, progress=progress)


@app.command("compare-search")
def compare_search(
    db: DbOption,
    seeds: Annotated[
        int, typer.Option("--seeds", max=MAX_COUNT, help="Seeds per stochastic strategy.")
    ] = 5,
    budget: Annotated[
        int,
        typer.Option(
            "--budget", max=MAX_COUNT, help="Simulations allowed to random, tpe and cmaes."
        ),
    ] = DEFAULT_BUDGET,
    strategies: Annotated[
        str, typer.Option("--strategies", help="Comma-separated strategies to compare.")
    ] = ",".join(STRATEGIES),
    out_dir: Annotated[
        Path, typer.Option("--out-dir", help="Folder of search_compare.png and .csv.")
    ] = Path("results/search"),
    gamma: GammaOption = None,
    i: IOption = None,
    j: JOption = None,
    ratio: RatioOption = None,
    effort: EffortOption = "ctrl_effort",
    scenario: ScenarioOption = None,
    scenario_key: ScenarioHashOption = None,
    solver: SolverOption = None,
    markdown: Annotated[
        bool, typer.Option("--markdown", help="Print the table as Markdown.")
    ] = False,
    tune: Annotated[
        bool,
        typer.Option(
            "--tune-greedy",
            help="Instead: Algorithm 1 for every tried (γ, i, j) on every r_o, best first.",
        ),
    ] = False,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Benchmark the strategies on a full sweep in oracle mode: regret and simulations per r_o.

    The grid's best score of each r_o is scored over all grid runs of that r_o; a strategy's answer is scored on the same scale (its grid score), so regrets are comparable.
    """  # noqa: E501
    configure_logging(verbose)
    _quiet_optuna(verbose)
    with cli_errors():
        import pandas as pd

        from ..search.compare import (
            benchmark,
            context_markdown,
            greedy_goal,
            grid_context,
            markdown_table,
            plot_curves,
            summarise,
        )

        names = [s.strip() for s in strategies.split(",") if s.strip()]
        if not names:
            raise ConfigError("--strategies is empty")
        for name in names:
            if name not in STRATEGIES:
                raise ConfigError(f"unknown strategy {name!r}; available: {', '.join(STRATEGIES)}")
        make_strategy("greedy", gamma=gamma, i=i, j=j, ratio=ratio)  # validates γ, i, j, ratio
        check_budget(budget)
        History(effort)
        if not tune:
            check_output_path(out_dir / "search_compare.png", (".png",), option="--out-dir")
            check_output_path(out_dir / "search_compare.csv", (".csv",), option="--out-dir")
        store, oracle = _open_oracle(db, scenario, scenario_key, solver)
        store.close()
        if tune:
            _tune(oracle, 1.3 if ratio is None else ratio, effort, json_out)
            return
        if json_out or markdown:
            trials = benchmark(
                oracle,
                strategies=names,
                seeds=seeds,
                budget=budget,
                effort=effort,
                gamma=gamma,
                i=i,
                j=j,
                ratio=ratio,
            )
        else:
            with err_console.status("comparing") as status:
                trials = benchmark(
                    oracle,
                    strategies=names,
                    seeds=seeds,
                    budget=budget,
                    effort=effort,
                    gamma=gamma,
                    i=i,
                    j=j,
                    ratio=ratio,
                    progress=status.update,
                )
        summary = summarise(trials)
        plot = write_atomically(
            out_dir / "search_compare.png",
            lambda path: plot_curves(trials, path),
            option="--out-dir",
        )
        rows = pd.DataFrame([t.as_row() for t in trials])
        csv = write_atomically(
            out_dir / "search_compare.csv",
            lambda path: rows.to_csv(path, index=False),
            option="--out-dir",
        )
    sizes = {r: len(oracle.grid_points(r)) for r in oracle.radii}
    context = grid_context(oracle, effort)
    goal = greedy_goal(trials)
    if json_out:
        print_json(
            {
                "oracle_rule": ORACLE_RULE,
                "grid_runs_per_r_o": {f"{r:g}": n for r, n in sizes.items()},
                "summary": summary.to_dict("records"),
                "grid": context.to_dict("records"),
                "greedy_goal": goal,
                "plot": str(plot),
                "csv": str(csv),
            }
        )
        return
    if markdown:
        typer.echo(markdown_table(summary))
        typer.echo("")
        typer.echo(context_markdown(context))
        if goal:
            typer.echo("")
            typer.echo(goal)
        return
    table = Table(show_header=True, header_style="bold")
    for column in (
        "r_o",
        "strategy",
        "seeds",
        "sims",
        "regret mean",
        "regret max",
        "best visited",
        "sims to 1 %",
        "sims to 5 %",
    ):
        table.add_column(column, justify="left" if column == "strategy" else "right")
    for line in markdown_table(summary).splitlines()[2:]:
        table.add_row(*[cell.strip() for cell in line.strip("|").split("|")])
    console.print(table)
    console.print(
        f"oracle mode on {db} ({', '.join(f'{r:g}: {n}' for r, n in sizes.items())} grid runs "
        f"per r_o): {ORACLE_RULE}. Regret = 1 − grid score of the answer / grid best."
    )
    if goal:
        console.print(goal)
    console.print(f"plot: {plot}; per-search rows: {csv}")


def _tune(oracle: GridOracle, ratio: float, effort: str, json_out: bool) -> None:
    from ..search.compare import TUNE_GAMMAS, TUNE_IS, TUNE_JS, tune_greedy

    with err_console.status(f"tuning Algorithm 1 on {len(oracle.radii)} radii"):
        summary, held_out = tune_greedy(oracle, ratio=ratio, effort=effort)
    if json_out:
        print_json(
            {
                "tried": {"gamma": list(TUNE_GAMMAS), "i": list(TUNE_IS), "j": list(TUNE_JS)},
                "ratio": ratio,
                "summary": summary.to_dict("records"),
                "held_out": held_out.to_dict("records"),
            }
        )
        return
    n = len(oracle.radii)
    lines = [
        f"Algorithm 1 tried with γ ∈ {{{', '.join(f'{g:g}' for g in TUNE_GAMMAS)}}}, "
        f"i, j ∈ {{1, 2, 3}}, ratio {ratio:g}: radii passed = stopped within 49 simulations "
        "with regret ≤ 5 %.",
        "",
        "| γ | i | j | radii passed | sims mean | sims max | regret mean | regret max |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in summary.to_dict("records"):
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
    for row in held_out.to_dict("records"):
        lines.append(
            f"| {float(row['r_o']):g} | {float(row['gamma']):g} | {int(row['i'])} "
            f"| {int(row['j'])} | {int(row['simulations'])} | {100 * float(row['regret']):.1f} % "
            f"| {'yes' if row['passed'] else 'no'} |"
        )
    typer.echo("\n".join(lines))
