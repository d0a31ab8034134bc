"""``cbfsweep score | dataset | train | predict | validate``: from a swept database to gains.

score → the ``scores`` table; dataset → the top-k training table (the paper's Table 1);
train → a gain-prediction model file; predict → κ1, κ2 for one radius (and a run with them);
validate → runs at held-out radii judged against a local grid. See docs/scoring.md.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import pandas as pd
import typer
from rich import box
from rich.markup import escape
from rich.table import Table

from ..core.cbf import AUTO
from ..core.config import RunSpec, load_scenario
from ..core.simulate import Simulator
from ..exceptions import ConfigError
from ..pipeline.dataset import (
    FORMATS,
    feature_columns,
    resolve_scenario_hash,
    robust_top_k,
    top_k,
    write_dataset,
)
from ..pipeline.grids import LOCAL_FACTOR
from ..results.robust import RobustSettings, best_pairs, write_robust_scores
from ..results.score import (
    EFFORTS,
    NORMALISATIONS,
    SAFETIES,
    ScoreSummary,
    judged_runs,
    outcome_counts,
    ranked_runs,
    ranking_agreement,
    scoring_inputs,
    write_scores,
)
from ..results.store import Store
from ..search.refine import check_refine_budget
from .common import (
    MAX_COUNT,
    MAX_SEED,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    print_json,
    protects_arm,
    strict_float,
)
from .options import REFINE_DB, DbOption, JsonOption, RefineDbOption, RefineOption, VerboseOption
from .refinement import print_refinement, refine_prediction
from .robust_view import print_robust
from .run_summary import print_summary, result_payload

if TYPE_CHECKING:  # scikit-learn and skops take seconds to import: train/predict/validate only
    from ..pipeline.surrogate import GainPrediction
    from ..pipeline.train import Training
    from ..pipeline.validate import Validation

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()

ScenarioHashOption = Annotated[
    str | None,
    typer.Option(
        "--scenario-hash",
        help="Scenario to use when the database holds several (cbfsweep scenarios lists them).",
    ),
]
ScenarioFileOption = Annotated[
    Path | None,
    typer.Option(
        "--scenario",
        help="TOML file whose [scenario] names the scenario instead of --scenario-hash.",
    ),
]


def _choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
    return value


def _table(*columns: str, title: str | None = None) -> Table:
    """A compact table with right-aligned, unwrapped columns (headers are plain text)."""
    table = Table(
        box=box.SIMPLE_HEAD, pad_edge=False, padding=(0, 1, 0, 0), header_style="bold", title=title
    )
    for column in columns:
        table.add_column(escape(column), justify="right", no_wrap=True)
    return table


def _count(n: int, noun: str, plural: str | None = None) -> str:
    """``1 radius``, ``2 radii``, ``0 rows``: ``n`` and the noun in its number."""
    return f"{n} {noun if n == 1 else (plural or noun + 's')}"


def _records(frame: pd.DataFrame) -> list[dict[str, Any]]:
    return [
        {str(k): (v.item() if hasattr(v, "item") else v) for k, v in row.items()}
        for row in frame.to_dict(orient="records")
    ]


@app.command()
def score(
    db: DbOption,
    effort: Annotated[
        str,
        typer.Option(
            "--effort", help="Effort of the score: ctrl_effort (paper) or ctrl_effort_dyn."
        ),
    ] = "ctrl_effort",
    normalise: Annotated[
        str,
        typer.Option(
            "--normalise", help="Minima per scenario and r_o (scenario) or over all runs."
        ),
    ] = "scenario",
    compare: Annotated[
        bool,
        typer.Option("--compare", help="Also compare the rankings of both efforts per r_o."),
    ] = False,
    safety: Annotated[
        str,
        typer.Option(
            "--safety",
            help="Which collision makes a run not good: ee (the paper's end-effector sphere), "
            "arm (any body sphere) or mesh (the URDF collision meshes).",
        ),
    ] = "ee",
    margin: Annotated[
        float,
        typer.Option(
            "--margin",
            parser=strict_float,
            metavar="METRES",
            help="A good run needs at least this clearance [m] (default 0).",
        ),
    ] = 0.0,
    robust: Annotated[
        bool,
        typer.Option(
            "--robust",
            help="Also score each gain pair over its sampled plants (run --samples; "
            "docs/scoring.md).",
        ),
    ] = False,
    alpha: Annotated[
        float,
        typer.Option(
            "--alpha",
            parser=strict_float,
            metavar="FRACTION",
            help="With --robust: the fraction of samples that may be unsafe (default 0).",
        ),
    ] = 0.0,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Score every run (replacing the scores table) and summarise the outcomes per r_o."""
    configure_logging(verbose)
    with cli_errors():
        _choice("--effort", effort, EFFORTS)
        _choice("--normalise", normalise, NORMALISATIONS)
        _choice("--safety", safety, SAFETIES)
        if alpha and not robust:
            raise ConfigError("--alpha needs --robust (it judges the sampled plants)")
        settings = RobustSettings(alpha, margin, effort=effort, safety=safety)
        with Store.open(db) as store:
            summary = write_scores(store, effort, normalise, safety, margin)
            best = _with_clearances(store, ranked_runs(store, rank_max=1))
            if robust:
                robust_summary, table = write_robust_scores(store, settings)
                print_robust(robust_summary, best_pairs(table, best), json_out)
                return
            sampled = set(store.sample_frame()["scenario_hash"])
            counts = outcome_counts(store)
            counts = counts[~counts["scenario_hash"].isin(sampled)]
            judged = judged_runs(store)
            judged = judged[~judged["scenario_hash"].isin(sampled)]
            keys = judged["scenario_hash"].unique()
            arm = {key for key in keys if protects_arm(store.scenario(key))}
            agreement = ranking_agreement(scoring_inputs(store)) if compare else None
    _print_scores(summary, counts, best, judged, arm, agreement, json_out)


#: The clearances of a best run that ``score`` shows: the end effector's, the arm's body
#: spheres', the collision meshes' [m].
CLEARANCES = ("min_clearance", "min_clearance_arm", "min_clearance_mesh")
#: The outcome columns of ``score``'s tables, in order.
OUTCOMES = ("good", "collided", "stalled", "diverged", "failed")


def _with_clearances(store: Store, best: pd.DataFrame) -> pd.DataFrame:
    """``best`` with the :data:`CLEARANCES` of each run (NaN where not stored)."""
    rows = store.runs_by_id(best["run_id"].astype(str))
    values = {
        name: [float(rows.get(str(r), {}).get(name, math.nan)) for r in best["run_id"]]
        for name in CLEARANCES
    }
    return best.assign(**values)


def _split_counts(judged: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Runs of each outcome per (scenario_hash, r_o): of the grid runs, and of the others
    (held-out validation runs and searches' runs: scored, never ranked)."""
    keys = ["scenario_hash", "r_o"]
    out = []
    for part in (judged[judged["grid_run"]], judged[~judged["grid_run"]]):
        if part.empty:
            out.append(pd.DataFrame(columns=[*keys, "runs", *OUTCOMES]))
            continue
        tally = pd.crosstab([part[k] for k in keys], part["status"])
        tally = tally.reindex(columns=list(OUTCOMES), fill_value=0)
        tally.insert(0, "runs", tally.sum(axis=1))
        out.append(tally.reset_index())
    return out[0], out[1]


def _print_grid_radii(grid_counts: pd.DataFrame, best: pd.DataFrame, arm: set[str]) -> None:
    """The table of the grid runs per r_o: outcomes, the best run and its clearances [m] (the
    arm's where its scenario protects the arm, the meshes' where they were computed)."""
    table = grid_counts.merge(
        best[["scenario_hash", "r_o", "k1", "k2", "score", "run_id", *CLEARANCES]],
        on=["scenario_hash", "r_o"],
        how="left",
    )
    table["min_clearance_arm"] = table["min_clearance_arm"].where(table["scenario_hash"].isin(arm))
    shown = [c for c in CLEARANCES if table[c].notna().any()] if len(table) else []
    several = table["scenario_hash"].nunique() > 1
    out = _table(
        *(("scenario",) if several else ()),
        "r_o [m]",
        "runs",
        *OUTCOMES,
        "best run",
        "κ1, κ2",
        "score",
        *(f"{name} [m]" for name in shown),
    )
    for row in _records(table):
        cells = [str(row["scenario_hash"])] if several else []
        cells += [f"{row['r_o']:g}", str(int(row["runs"]))]
        cells += [str(int(row[c])) for c in OUTCOMES]
        if isinstance(row["k1"], float) and math.isfinite(row["k1"]):
            cells += [str(row["run_id"]), f"({row['k1']:g}, {row['k2']:g})", f"{row['score']:.4f}"]
            cells += ["—" if math.isnan(row[c]) else f"{row[c]:.4f}" for c in shown]
        else:
            cells += ["—", "—", "no good run", *("—" for _ in shown)]
        out.add_row(*cells)
    console.print("grid runs, ranked per r_o (the best run and its clearances):")
    console.print(out)


def _print_other_radii(other_counts: pd.DataFrame, several: bool) -> None:
    """The table of the runs no grid sweep holds (held-out validation, searches) per r_o."""
    out = _table(
        *(("scenario",) if several else ()),
        "r_o [m]",
        "runs",
        *OUTCOMES,
    )
    for row in _records(other_counts):
        cells = [str(row["scenario_hash"])] if several else []
        cells += [f"{row['r_o']:g}", str(int(row["runs"]))]
        cells += [str(int(row[c])) for c in OUTCOMES]
        out.add_row(*cells)
    console.print("other runs (held-out validation, searches), scored but never ranked:")
    console.print(out)


def _print_scores(
    summary: ScoreSummary,
    counts: pd.DataFrame,
    best: pd.DataFrame,
    judged: pd.DataFrame,
    arm: set[str],
    agreement: pd.DataFrame | None,
    json_out: bool,
) -> None:
    """The JSON object or the tables of ``score``: outcomes per r_o, the best run of each
    grid radius with its clearances, and the runs outside the grid apart."""
    effort, normalise = summary.effort, summary.normalise
    grid_counts, other_counts = _split_counts(judged)
    table = counts.merge(
        best[["scenario_hash", "r_o", "k1", "k2", "score", "run_id", *CLEARANCES]],
        on=["scenario_hash", "r_o"],
        how="left",
    ).merge(
        grid_counts[["scenario_hash", "r_o", "runs"]].rename(columns={"runs": "grid_runs"}),
        on=["scenario_hash", "r_o"],
        how="left",
    )
    table["grid_runs"] = table["grid_runs"].fillna(0).astype(int)
    if json_out:
        payload: dict[str, Any] = {
            "runs": summary.runs,
            "good": summary.good,
            "effort": summary.effort,
            "normalise": summary.normalise,
            "scored_at": summary.scored_at,
            "safety": summary.safety,
            "margin": summary.margin,
            "radii": _records(table),
        }
        if agreement is not None:
            payload["agreement"] = _records(agreement)
        print_json(payload)
        return
    console.print(
        f"scored {_count(summary.runs, 'run')} ({summary.good} good) with {effort}, "
        f"minima per {'scenario and r_o' if normalise == 'scenario' else 'database'}, "
        f"safety {summary.safety}" + (f", margin {summary.margin:g} m" if summary.margin else "")
    )
    _print_grid_radii(grid_counts, best, arm)
    if not other_counts.empty:
        _print_other_radii(other_counts, several=judged["scenario_hash"].nunique() > 1)
    if agreement is not None:
        console.print("ranking under ctrl_effort vs ctrl_effort_dyn (good runs of each r_o):")
        cmp = _table("r_o [m]", "good", "Kendall τ", "top-5 overlap", "best", "best (dyn)")
        for a in _records(agreement):
            cmp.add_row(
                f"{a['r_o']:g}",
                str(a["good"]),
                f"{a['kendall_tau']:.3f}",
                f"{a['top_k_overlap']}/{min(5, a['good'])}",
                f"({a['best_k1']:g}, {a['best_k2']:g})",
                f"({a['best_k1_dyn']:g}, {a['best_k2_dyn']:g})",
            )
        console.print(cmp)


@app.command()
def dataset(
    db: DbOption,
    out: Annotated[Path, typer.Option("--out", help="Training table, .csv or .parquet.")],
    k: Annotated[
        int,
        typer.Option("--top-k", min=1, max=MAX_COUNT, help="Good runs kept per r_o, best first."),
    ] = 5,
    scenario_hash: ScenarioHashOption = None,
    scenario_file: ScenarioFileOption = None,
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
        "table": _records(table),
    }
    points = table["scenario_hash"].nunique() if features else 1
    if features:
        payload.update(points=points, features=features)
    if json_out:
        print_json(payload)
        return
    family = f"{_count(points, 'scenario point')}, " if features else ""
    console.print(
        f"wrote {_count(len(table), 'row')} ({family}"
        f"{_count(len(per_radius), 'radius', 'radii')}, top {k}"
        f"{' by the robust score' if robust else ''}) to {out}"
    )
    if short:
        console.print(
            f"[yellow]fewer than {_count(k, 'good run')} at r_o = {', '.join(short)} m[/]"
        )
    view = _table("r_o [m]", *features, "rank", "κ1", "κ2", "score")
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
    scenario_hash: ScenarioHashOption = None,
    scenario_file: ScenarioFileOption = None,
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

        _choice("--model", model, MODEL_KINDS)
        _choice("--target-space", target_space, TARGET_SPACES)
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
                "metadata": fitted.metadata.as_dict(),
                "cv": summary,
                "cv_folds": _records(folds) if folds is not None else None,
                "cv_simulated": _records(closed) if closed is not None else None,
                "loso": training.loso_summary,
                "loso_folds": _records(training.loso) if training.loso is not None else None,
            }
        )
        return
    meta = fitted.metadata
    ranges = "; ".join(
        f"{name} ∈ [{lo:g}, {hi:g}]{' m' if name == 'r_o' else ''}"
        for name, (lo, hi) in meta.ranges.items()
    )
    console.print(
        f"trained {what} on {_count(meta.dataset_rows, 'row')}, {ranges}; gains clipped to "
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
            f"{_count(int(figures['points']), 'scenario point')}; regret vs each point's grid "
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
    view = _table(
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
    for row in _records(rows):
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
    view = _table(*columns, title="leave-one-radius-out")
    sims = _records(closed) if closed is not None else [None] * len(folds)
    for row, sim in zip(_records(folds), sims, strict=True):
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


def _prediction_lines(prediction: GainPrediction, kind: str) -> list[str]:
    p = prediction
    at = "".join(f", {name} = {value:g}" for name, value in p.features.items())
    lines = [f"r_o = {p.r_o:g} m{at} ({kind}): κ1 = {p.k1:.3f}, κ2 = {p.k2:.3f}"]
    if p.k1_interval is not None and p.k2_interval is not None:
        lines.append(
            f"95 % interval: κ1 ∈ [{p.k1_interval[0]:.2f}, {p.k1_interval[1]:.2f}], "
            f"κ2 ∈ [{p.k2_interval[0]:.2f}, {p.k2_interval[1]:.2f}]"
        )
    if p.clipped:
        lines.append(
            f"[yellow]clipped {', '.join(p.clipped)} to the grid's gain range "
            f"(raw κ1 = {p.raw_k1:g}, κ2 = {p.raw_k2:g})[/]"
        )
    if p.extrapolated:
        outside = ", ".join(p.out_of_range) or "r_o"
        lines.append(f"[yellow]{outside} outside the trained range: extrapolation[/]")
    return lines


@app.command()
def predict(
    model_path: Annotated[Path, typer.Option("--model", help="Model file (cbfsweep train).")],
    r_o: Annotated[
        float, typer.Option("--r-o", parser=strict_float, help="Obstacle radius [m], > 0.")
    ],
    simulate: Annotated[
        bool, typer.Option("--simulate", help="Run the scenario with the predicted gains.")
    ] = False,
    scenario: Annotated[
        Path | None,
        typer.Option(
            "--scenario",
            help="TOML file whose [scenario] overrides defaults; must be the model's own, "
            "except in the features a family model learned, which it gives.",
        ),
    ] = None,
    solver: Annotated[str, typer.Option("--solver", help="QP path of --simulate.")] = AUTO,
    refine: RefineOption = None,
    refine_db: RefineDbOption = REFINE_DB,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Predict κ1, κ2 for one radius; with --simulate, run them and report the metrics.

    With --refine N, a local search starts at the prediction (simulation 1) and spends at most
    N simulations, stored in --db; the best gains found are reported (docs/search.md).
    """
    configure_logging(verbose)
    with cli_errors():
        from ..pipeline.surrogate import GainModel

        if refine is not None:
            check_refine_budget(refine)
        gain_model = GainModel.load(model_path)
        given = load_scenario(scenario) if scenario is not None else None
        features = gain_model.features_of(given)  # a family model's, before anything runs
        if given is not None or simulate or refine is not None:
            scenario_obj = gain_model.scenario_for(given, f"--scenario {scenario}")
        prediction = gain_model.predict(r_o, features)
        result = None
        if simulate and refine is None:  # refine's simulation 1 is the prediction's run
            spec = RunSpec(prediction.r_o, prediction.k1, prediction.k2)
            result = Simulator(scenario_obj, solver).run(spec)
        refined = None
        if refine is not None:
            refined = refine_prediction(
                refine_db,
                scenario_obj,
                solver,
                prediction.r_o,
                prediction.k1,
                prediction.k2,
                refine,
                gain_model.metadata.gain_range,
                quiet=json_out,
            )
    if json_out:
        payload: dict[str, Any] = {
            "model": gain_model.kind,
            "scenario_hash": gain_model.metadata.scenario_hash or None,
            **prediction.as_dict(),
        }
        if result is not None:
            payload.update(result_payload(result))
        if refined is not None:
            payload.update(refined.as_dict())
        print_json(payload)
        return
    for line in _prediction_lines(prediction, gain_model.kind):
        console.print(line)
    if result is not None:
        print_summary(result, protects_arm(scenario_obj))
        verdict = (
            "a good run"
            if result.metrics.good_run
            else f"NOT a good run ({result.metrics.outcome})"
        )
        console.print(f"good_run = {result.metrics.good_run}: the predicted gains give {verdict}")
    if refined is not None:
        print_refinement(refined)


@app.command()
def validate(
    model_path: Annotated[Path, typer.Option("--model", help="Model file (cbfsweep train).")],
    db: DbOption,
    radii: Annotated[
        str, typer.Option("--radii", help="Held-out radii [m], comma-separated.")
    ] = "0.12,0.35,0.45,0.55",
    jobs: Annotated[
        int, typer.Option("--jobs", min=1, max=MAX_COUNT, help="Parallel simulations.")
    ] = 2,
    factor: Annotated[
        float,
        typer.Option(
            "--factor", parser=strict_float, help="Ratio between neighbours of the 3×3 local grid."
        ),
    ] = LOCAL_FACTOR,
    solver: Annotated[str, typer.Option("--solver", help="QP path of the simulations.")] = AUTO,
    scenario_hash: ScenarioHashOption = None,
    scenario_file: ScenarioFileOption = None,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Simulate the model's gains at held-out radii; good run or not, and score vs a local grid.

    Exit code 0 when every radius is a good run, 1 when one is not, 2 for bad input.
    """
    configure_logging(verbose)
    with cli_errors():
        from ..pipeline.surrogate import GainModel, parse_radii
        from ..pipeline.validate import validate_in_database

        values = parse_radii(radii)
        gain_model = GainModel.load(model_path)
        validation = validate_in_database(
            db,
            gain_model,
            values,
            scenario_hash_option=scenario_hash,
            scenario_file=scenario_file,
            solver=solver,
            jobs=jobs,
            factor=factor,
        )
    _print_validation(validation, json_out)
    if validation.failures:
        raise typer.Exit(1)


def _print_validation(validation: Validation, json_out: bool) -> None:
    """The JSON object or the table of ``validate``."""
    results, failures = validation.radii, validation.failures
    key, effort, factor = validation.scenario_hash, validation.effort, validation.factor
    if json_out:
        print_json(validation.as_dict())
    else:
        view = _table(
            "r_o [m]", "κ1", "κ2", "outcome", "clearance", "rel. score", "good nbrs", "best nbr"
        )
        for r in results:
            p = r.prediction
            marks = "".join(
                [
                    "*" if not r.held_out else "",
                    "†" if p.extrapolated else "",
                    "‡" if p.clipped else "",
                ]
            )
            colour = "green" if r.good_run else "red"
            view.add_row(
                f"{p.r_o:g}{marks}",
                f"{p.k1:.2f}",
                f"{p.k2:.2f}",
                f"[{colour}]{r.metrics.outcome}[/]",
                f"{r.metrics.min_clearance:.4f}",
                f"{r.relative_score:.3f}",
                f"{sum(r.local_good)}/{len(r.local_gains)}",
                f"({r.best_k1:.3g}, {r.best_k2:.3g})" if r.best_k1 == r.best_k1 else "—",
            )
        view.caption = (
            "clearance: min distance to the obstacle \\[m]; rel. score: the prediction's score "
            "within its 3×3 neighbourhood / the best there"
            + ("; * a training radius" if any(not r.held_out for r in results) else "")
            + (
                "; † outside the trained range"
                if any(r.prediction.extrapolated for r in results)
                else ""
            )
            + ("; ‡ gains clipped" if any(r.prediction.clipped for r in results) else "")
        )
        console.print(
            f"{validation.model_kind} model, scenario {key}, local grid ×{factor:g}, "
            f"score on {effort}"
        )
        console.print(view)
        if failures:
            bad = ", ".join(f"{r.prediction.r_o:g} m ({r.metrics.outcome})" for r in failures)
            console.print(f"[bold red]NOT every radius is a good run: {bad}[/]")
        else:
            every = (
                "the one radius is"
                if len(results) == 1
                else f"every one of the {len(results)} radii is"
            )
            console.print(f"[bold green]{every} a good run[/]")
