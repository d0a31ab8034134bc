"""``cbfsweep dataset``: the top-k training table of a scored database (the paper's Table 1).

Per r_o (per scenario point and r_o for a family) the top-k good runs, by the paper's score or,
with ``--robust``, by the robust score (docs/scoring.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import pandas as pd
import typer

from ..pipeline.dataset import (
    FORMATS,
    feature_columns,
    resolve_scenario_hash,
    robust_top_k,
    top_k,
    write_dataset,
)
from ..results.store import Store
from .common import MAX_COUNT, check_output_path, cli_errors, configure_logging, console, print_json
from .options import DbOption, DbScenarioFileOption, DbScenarioHashOption, JsonOption, VerboseOption
from .tables import compact_table, count_noun, records

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


@app.command()
def dataset(
    db: DbOption,
    out: Annotated[Path, typer.Option("--out", help="Training table, .csv or .parquet.")],
    k: Annotated[
        int,
        typer.Option("--top-k", min=1, max=MAX_COUNT, help="Good runs kept per r_o, best first."),
    ] = 5,
    scenario_hash: DbScenarioHashOption = None,
    scenario_file: DbScenarioFileOption = None,
    robust: Annotated[
        bool,
        typer.Option(
            "--robust",
            help="Rank the gain pairs by their robust score (score --robust) instead.",
        ),
    ] = False,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Export the training table: per r_o the top-k good runs (r_o, k1, k2, score, rank).

    A database holding a scenario family gives the top-k of each scenario point and r_o, with
    the point's feature columns and scenario_hash (docs/scoring.md).
    """
    configure_logging(verbose)
    with cli_errors():
        check_output_path(out, FORMATS, option="--out")
        with Store.open(db, read_only=True) as store:
            if scenario_hash is not None or scenario_file is not None:
                scenario_hash = resolve_scenario_hash(store, scenario_hash, scenario_file)
            table = (robust_top_k if robust else top_k)(store, k, scenario_hash)
        write_dataset(table, out)
    features = list(feature_columns(table))  # a family table (docs/scoring.md)
    per_radius = table.groupby("r_o").size()
    sizes = table.groupby(["scenario_hash", "r_o"] if features else ["r_o"]).size()
    groups = pd.DataFrame(sizes.rename("n")).reset_index()
    short_r = sorted({float(r) for r in groups.loc[groups["n"] < k, "r_o"]})
    short = [f"{r:g}" for r in short_r]
    payload: dict[str, Any] = {
        "out": str(out),
        "rows": len(table),
        "radii": len(per_radius),
        "top_k": k,
        "score": "robust" if robust else "paper",
        "short_radii": short,
        "table": records(table),
    }
    points = table["scenario_hash"].nunique() if features else 1
    if features:
        payload.update(points=points, features=features)
    if json_out:
        print_json(payload)
        return
    family = f"{count_noun(points, 'scenario point')}, " if features else ""
    console.print(
        f"wrote {count_noun(len(table), 'row')} ({family}"
        f"{count_noun(len(per_radius), 'radius', 'radii')}, top {k}"
        f"{' by the robust score' if robust else ''}) to {out}"
    )
    if short:
        console.print(
            f"[yellow]fewer than {count_noun(k, 'good run')} at r_o = {', '.join(short)} m[/]"
        )
    view = compact_table("r_o [m]", *features, "rank", "κ1", "κ2", "score")
    for row in table.to_dict("records"):
        view.add_row(
            f"{row['r_o']:g}",
            *(f"{row[name]:g}" for name in features),
            str(row["rank"]),
            f"{row['k1']:g}",
            f"{row['k2']:g}",
            f"{row['score']:.4f}",
        )
    console.print(view)
