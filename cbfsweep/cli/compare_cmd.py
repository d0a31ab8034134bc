"""``cbfsweep compare-search``: the search strategies benchmarked on a full sweep (oracle mode)."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from ..exceptions import ConfigError
from ..search import DEFAULT_BUDGET, STRATEGIES
from ..search.compare import (
    SUMMARY_COLUMNS,
    TUNE_GAMMAS,
    context_markdown,
    markdown_table,
    summary_cells,
)
from ..search.modes import ORACLE_RULE, Comparison, Tuning, compare_strategies
from ..search.modes import tune as tune_search
from .common import (
    MAX_COUNT,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    print_json,
    status,
    write_atomically,
)
from .options import DbOption, JsonOption, VerboseOption
from .search_setup import (
    MAX_ORACLE_BUDGET,
    EffortOption,
    GammaOption,
    IOption,
    JOption,
    RatioOption,
    ScenarioHashOption,
    ScenarioOption,
    SolverOption,
    open_oracle,
    quiet_optuna,
    search_settings,
)

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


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
    quiet_optuna(verbose)
    with cli_errors():
        names = _strategy_names(strategies)
        settings = search_settings("greedy", budget, 0, effort, gamma, i, j, ratio)
        if not tune:
            check_output_path(out_dir / "search_compare.png", (".png",), option="--out-dir")
            check_output_path(out_dir / "search_compare.csv", (".csv",), option="--out-dir")
        store, oracle = open_oracle(db, scenario, scenario_key, solver)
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
