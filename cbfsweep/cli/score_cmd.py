"""``cbfsweep score``: score every run of a swept database and summarise the outcomes per r_o.

The ``scores`` table and, with ``--robust``, the robust score over sampled plants
(docs/scoring.md).
"""

from __future__ import annotations

import math
from typing import Annotated, Any

import pandas as pd
import typer

from ..exceptions import ConfigError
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
from .common import cli_errors, configure_logging, console, print_json, protects_arm, strict_float
from .options import DbOption, JsonOption, VerboseOption
from .robust_view import print_robust
from .tables import choice, compact_table, count_noun, records

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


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
        choice("--effort", effort, EFFORTS)
        choice("--normalise", normalise, NORMALISATIONS)
        choice("--safety", safety, SAFETIES)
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
    out = compact_table(
        *(("scenario",) if several else ()),
        "r_o [m]",
        "runs",
        *OUTCOMES,
        "best run",
        "κ1, κ2",
        "score",
        *(f"{name} [m]" for name in shown),
    )
    for row in records(table):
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
    out = compact_table(
        *(("scenario",) if several else ()),
        "r_o [m]",
        "runs",
        *OUTCOMES,
    )
    for row in records(other_counts):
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
            "radii": records(table),
        }
        if agreement is not None:
            payload["agreement"] = records(agreement)
        print_json(payload)
        return
    console.print(
        f"scored {count_noun(summary.runs, 'run')} ({summary.good} good) with {effort}, "
        f"minima per {'scenario and r_o' if normalise == 'scenario' else 'database'}, "
        f"safety {summary.safety}" + (f", margin {summary.margin:g} m" if summary.margin else "")
    )
    _print_grid_radii(grid_counts, best, arm)
    if not other_counts.empty:
        _print_other_radii(other_counts, several=judged["scenario_hash"].nunique() > 1)
    if agreement is not None:
        console.print("ranking under ctrl_effort vs ctrl_effort_dyn (good runs of each r_o):")
        cmp = compact_table("r_o [m]", "good", "Kendall τ", "top-5 overlap", "best", "best (dyn)")
        for a in records(agreement):
            cmp.add_row(
                f"{a['r_o']:g}",
                str(a["good"]),
                f"{a['kendall_tau']:.3f}",
                f"{a['top_k_overlap']}/{min(5, a['good'])}",
                f"({a['best_k1']:g}, {a['best_k2']:g})",
                f"({a['best_k1_dyn']:g}, {a['best_k2_dyn']:g})",
            )
        console.print(cmp)
