"""``cbfsweep report``: the paper's figures and tables from a results database."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..report import build_report
from ..store import Store
from ..surrogate import parse_radii
from . import app
from .common import MAX_COUNT, DbOption, VerboseOption, cli_errors, configure_logging, console


@app.command()
def report(
    db: DbOption,
    out: Annotated[Path, typer.Option("--out", help="Folder for index.html, report.md, PNGs.")],
    model: Annotated[
        Path | None, typer.Option("--model", help="Trained gain model: adds Figure 3.")
    ] = None,
    predicted_radii: Annotated[
        str, typer.Option("--predicted-radii", help="Radii of Figure 3 [m], comma-separated.")
    ] = "0.12,0.45",
    validation: Annotated[
        Path | None,
        typer.Option(
            "--validation", help="JSON of `cbfsweep validate --json > FILE` (or a CSV of its rows)."
        ),
    ] = None,
    search: Annotated[
        Path | None,
        typer.Option("--search", help="Table from `cbfsweep compare-search` (.csv)."),
    ] = None,
    search_plot: Annotated[
        Path | None, typer.Option("--search-plot", help="Plot from `cbfsweep compare-search`.")
    ] = None,
    top_k: Annotated[
        int, typer.Option("--top-k", min=1, max=MAX_COUNT, help="Runs per r_o in Table 1.")
    ] = 5,
    verbose: VerboseOption = False,
) -> None:
    """Write a self-contained HTML (and Markdown) report with the paper's figures."""
    configure_logging(verbose)
    with cli_errors():
        radii = parse_radii(predicted_radii)
        for path in (model, validation, search, search_plot):
            if path is not None and not path.is_file():
                from ..exceptions import ConfigError

                raise ConfigError(f"{path}: no such file")
        with Store.open(db) as store:
            result = build_report(
                store,
                out,
                model=model,
                validation=validation,
                search=search,
                search_plot=search_plot,
                top_k=top_k,
                predicted_radii=radii,
                progress=lambda msg: console.print(f"[dim]{msg}[/]"),
            )
    console.print(f"report: {result.index_html}")
