"""``cbfsweep train``: a gain-prediction model file fitted on a training table, with its CV.

Leave-one-radius-out (and simulated folds with ``--simulate-cv``), leave-one-scenario-out of a
family table (``--loso``); docs/scoring.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import pandas as pd
import typer
from rich.table import Table

from .common import (
    MAX_COUNT,
    MAX_SEED,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    print_json,
)
from .options import DbScenarioFileOption, DbScenarioHashOption, JsonOption, VerboseOption
from .tables import choice, compact_table, count_noun, records

if TYPE_CHECKING:  # scikit-learn and skops take seconds to import
    from ..pipeline.train import Training

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


@app.command()
def train(
    dataset_path: Annotated[
        Path, typer.Option("--dataset", help="Training table from cbfsweep dataset.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Model file to write (.skops).")],
    model: Annotated[
        str, typer.Option("--model", help="mlp (the paper's network), gp, or interp.")
    ] = "mlp",
    seed: Annotated[int, typer.Option("--seed", min=0, max=MAX_SEED, help="Seed of the fit.")] = 0,
    target_space: Annotated[
        str,
        typer.Option("--target-space", help="Targets before [0, 1] scaling: linear or log."),
    ] = "linear",
    db: Annotated[
        Path | None,
        typer.Option("--db", help="The sweep: clipping range of the gains, --simulate-cv runs."),
    ] = None,
    simulate_cv: Annotated[
        bool,
        typer.Option("--simulate-cv", help="Simulate each CV fold's prediction (needs --db)."),
    ] = False,
    jobs: Annotated[
        int, typer.Option("--jobs", min=1, max=MAX_COUNT, help="Parallel simulations.")
    ] = 2,
    scenario_hash: DbScenarioHashOption = None,
    scenario_file: DbScenarioFileOption = None,
    loso: Annotated[
        bool,
        typer.Option(
            "--loso",
            help="Family table: leave each scenario point out, simulate the held-out "
            "prediction and report its regret against the point's grid best (needs --db).",
        ),
    ] = False,
    top_ranks: Annotated[
        int | None,
        typer.Option(
            "--top-ranks",
            min=1,
            max=MAX_COUNT,
            help="Fit on the rows of rank ≤ K of each (point, r_o) only (default: every row).",
        ),
    ] = None,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Fit a gain-prediction model on a training table and report leave-one-radius-out CV.

    The model records the scenario of the table's runs (that of --db, or --scenario FILE) and
    is valid only for it: predict and validate run it there. A family table (feature columns
    besides r_o) is fitted on every feature; --loso cross-validates it by scenario point.
    """
    configure_logging(verbose)
    with cli_errors():
        from ..pipeline.surrogate import MODEL_KINDS, MODEL_SUFFIX, TARGET_SPACES
        from ..pipeline.train import FitSettings, TrainingOptions, train_in_database

        choice("--model", model, MODEL_KINDS)
        choice("--target-space", target_space, TARGET_SPACES)
        check_output_path(out, (MODEL_SUFFIX,), option="--out")
        training = train_in_database(
            dataset_path,
            FitSettings(model, seed, target_space, top_ranks),
            TrainingOptions(db, simulate_cv, loso, jobs, scenario_hash, scenario_file),
        )
        training.model.save(out)
    _print_training(training, out, f"{model} ({target_space} targets, seed {seed})", json_out)


def _print_training(training: Training, out: Path, what: str, json_out: bool) -> None:
    """The JSON object or the lines and CV table of ``train``."""
    fitted, folds, closed, summary = (
        training.model,
        training.folds,
        training.simulated,
        training.summary,
    )
    if json_out:
        print_json(
            {
                "out": str(out),
                "score": fitted.metadata.score,
                "metadata": fitted.metadata.as_dict(),
                "cv": summary,
                "cv_folds": records(folds) if folds is not None else None,
                "cv_simulated": records(closed) if closed is not None else None,
                "loso": training.loso_summary,
                "loso_folds": records(training.loso) if training.loso is not None else None,
            }
        )
        return
    meta = fitted.metadata
    ranges = "; ".join(
        f"{name} ∈ [{lo:g}, {hi:g}]{' m' if name == 'r_o' else ''}"
        for name, (lo, hi) in meta.ranges.items()
    )
    console.print(
        f"trained {what} on {count_noun(meta.dataset_rows, 'row')} ranked by the "
        f"{meta.score} score, {ranges}; gains clipped to "
        f"[{meta.gain_range[0]:g}, {meta.gain_range[1]:g}]; wrote {out}"
    )
    if meta.scenario_hash and meta.scenario_features:
        console.print(
            f"the model records scenario {meta.scenario_hash} and is valid for scenarios that "
            f"differ from it only in {', '.join(meta.scenario_features)}"
        )
    elif meta.scenario_hash:
        console.print(f"the model is valid for scenario {meta.scenario_hash} only")
    elif meta.scenario_features:
        console.print(
            "[yellow]no --db or --scenario: the model records no scenario of its family, so "
            "predict --scenario FILE runs FILE's fields (the defaults where FILE gives none) "
            "unchecked against the family's; give --db, the database the family was built in[/]"
        )
    else:
        console.print(
            "[yellow]no --db or --scenario: the model records no scenario, and predict "
            "--simulate will assume the default one[/]"
        )
    if training.loso is not None and training.loso_summary is not None:
        console.print(_loso_table(training.loso, meta.scenario_features))
        figures = training.loso_summary
        console.print(
            f"LOSO: {figures['good']}/{figures['runs']} held-out runs good over "
            f"{count_noun(int(figures['points']), 'scenario point')}; regret vs each point's grid "
            f"best mean {figures['regret_mean']:.1%}, worst {figures['regret_max']:.1%}"
        )
    if meta.scenario_features and training.loso is None:
        console.print("[yellow]a family table: no cross-validation without --loso[/]")
        return
    if folds is None or summary is None:
        if not meta.scenario_features:
            console.print("[yellow]fewer than three radii: no cross-validation[/]")
        return
    console.print(_cv_table(folds, closed))
    line = (
        f"LORO: MAE vs best κ1 {summary['mae_k1']:.2f}, κ2 {summary['mae_k2']:.2f}; "
        f"RMSE vs top-k κ1 {summary['rmse_k1']:.2f}, κ2 {summary['rmse_k2']:.2f}; "
        f"mean |log ratio| {summary['log_err']:.3f}"
    )
    if "coverage" in summary:
        line += f"; 95 % interval covers the best gains at {summary['coverage']:.0%} of radii"
    console.print(line)
    if closed is not None:
        console.print(
            f"simulated: {summary['good_folds']}/{len(closed)} held-out radii are good runs; "
            f"mean score vs the swept grid {summary['score_vs_grid']:.3f} "
            "(1 = as good as the best swept gains of that radius)"
        )


def _loso_table(rows: pd.DataFrame, features: tuple[str, ...]) -> Table:
    """The leave-one-scenario-out table: one row per held-out point and radius."""
    view = compact_table(
        *features,
        "r_o [m]",
        "κ1",
        "κ2",
        "outcome",
        "score",
        "grid best",
        "regret",
        title="leave-one-scenario-out",
    )
    for row in records(rows):
        colour = "green" if row["good_run"] else "red"
        view.add_row(
            *(f"{row[name]:g}" for name in features),
            f"{row['r_o']:g}",
            f"{row['k1']:.1f}",
            f"{row['k2']:.1f}",
            f"[{colour}]{row['outcome']}[/]",
            f"{row['score']:.3f}",
            f"{row['grid_best']:.3f}",
            f"{row['regret']:.1%}" if row["regret"] == row["regret"] else "—",
        )
    return view


def _cv_table(folds: pd.DataFrame, closed: pd.DataFrame | None) -> Table:
    """The leave-one-radius-out table: one row per fold (and its simulated outcome)."""
    columns = ["r_o [m]", "κ1", "best κ1", "κ2", "best κ2", "|log r|"]
    if "covered" in folds:
        columns.append("in 95%")
    if closed is not None:
        columns += ["outcome", "vs grid"]
    view = compact_table(*columns, title="leave-one-radius-out")
    sims = records(closed) if closed is not None else [None] * len(folds)
    for row, sim in zip(records(folds), sims, strict=True):
        cells = [
            f"{row['r_o']:g}",
            f"{row['k1']:.1f}",
            f"{row['best_k1']:g}",
            f"{row['k2']:.1f}",
            f"{row['best_k2']:g}",
            f"{row['log_err']:.2f}",
        ]
        if "covered" in row:
            cells.append("yes" if row["covered"] else "no")
        if sim is not None:
            colour = "green" if sim["good_run"] else "red"
            cells += [f"[{colour}]{sim['outcome']}[/]", f"{sim['score_vs_grid']:.3f}"]
        view.add_row(*cells)
    return view
