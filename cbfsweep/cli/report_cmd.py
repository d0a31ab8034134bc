"""``cbfsweep report``: the paper's figures and tables from a results database."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from ..pipeline.surrogate import parse_radii
from ..render.report import ReportSettings, build_report
from ..results.store import Store
from .common import (
    MAX_COUNT,
    cli_errors,
    configure_logging,
    console,
)
from .options import DbOption, VerboseOption

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


ModelOption = Annotated[
    list[Path] | None,
    typer.Option(
        "--model",
        help="Trained gain model: adds Figure 3. Repeat it (--model A --model B) to compare "
        "models; the first is Figure 3's, the paper's.",
    ),
]
PredictedRadiiOption = Annotated[
    str, typer.Option("--predicted-radii", help="Radii of Figure 3 [m], comma-separated.")
]
ValidationOption = Annotated[
    Path | None,
    typer.Option(
        "--validation", help="JSON of `cbfsweep validate --json > FILE` (or a CSV of its rows)."
    ),
]
SearchOption = Annotated[
    Path | None, typer.Option("--search", help="Table from `cbfsweep compare-search` (.csv).")
]
SearchPlotOption = Annotated[
    Path | None, typer.Option("--search-plot", help="Plot from `cbfsweep compare-search`.")
]
TopKOption = Annotated[
    int, typer.Option("--top-k", min=1, max=MAX_COUNT, help="Runs per r_o in Table 1.")
]
ScenarioHashOption = Annotated[
    str | None,
    typer.Option(
        "--scenario-hash",
        help="Scenario to draw (default: the one with the most runs; "
        "cbfsweep scenarios lists them).",
    ),
]
FamilyOption = Annotated[
    Path | None,
    typer.Option(
        "--family",
        help="Folder that `make family` wrote (build.json, train_*.json, offgrid.json, "
        "gains.skops): the family's report instead.",
    ),
]
ScenarioFileOption = Annotated[
    Path | None,
    typer.Option("--scenario", help="TOML file whose [scenario] names the scenario to draw."),
]


@app.command()
def report(
    db: DbOption,
    out: Annotated[Path, typer.Option("--out", help="Folder for index.html, report.md, PNGs.")],
    model: ModelOption = None,
    predicted_radii: PredictedRadiiOption = "0.12,0.45",
    validation: ValidationOption = None,
    search: SearchOption = None,
    search_plot: SearchPlotOption = None,
    top_k: TopKOption = 5,
    scenario_hash: ScenarioHashOption = None,
    scenario_file: ScenarioFileOption = None,
    family: FamilyOption = None,
    verbose: VerboseOption = False,
) -> None:
    """Write a self-contained HTML (and Markdown) report with the paper's figures.

    It draws one scenario of the database (the one with the most runs unless --scenario-hash
    or --scenario names another) and says which.
    """
    configure_logging(verbose)
    with cli_errors({"radii": "--predicted-radii"}):
        radii = parse_radii(predicted_radii)
        with Store.open(db, read_only=True) as store:
            settings = ReportSettings(
                model=model,
                validation=validation,
                search=search,
                search_plot=search_plot,
                top_k=top_k,
                predicted_radii=radii,
                scenario_hash=scenario_hash,
                scenario_file=scenario_file,
            )
            result = build_report(
                store,
                out,
                settings,
                progress=lambda msg: console.print(f"[dim]{escape(msg)}[/]"),
                family=family,
            )
    console.print(f"report: {escape(str(result.index_html))} — {escape(result.scenario_note)}")
