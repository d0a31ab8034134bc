"""The tables of a report: Table 1, the best gains per r_o, the models compared, the search
comparison, the held-out validation and the provenance of the sweeps.

Each is a DataFrame built from the store's named queries and the checked inputs
(:mod:`cbfsweep.render.report_inputs`); :mod:`cbfsweep.render.report_writer` formats them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Hashable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from ..exceptions import StoreError
from ..pipeline.dataset import top_k as stored_top_k
from ..results.score import best_first, score_frame
from ..results.store import Store
from .report_source import score_source

if TYPE_CHECKING:
    from ..pipeline.surrogate import GainModel
    from .report_figures import PredictedRun


def training_table(store: Store, scenario_hash: str, k: int) -> tuple[pd.DataFrame, str]:
    """The paper's Table 1 as ``cbfsweep dataset --top-k k`` writes it, and its caption.

    Read with :func:`cbfsweep.pipeline.dataset.top_k` from the stored scores; empty, with a caption
    saying why, when nothing is scored or no run of the scenario is good.
    """
    source = score_source(store)
    if not source.stored:
        return pd.DataFrame(), (
            "The paper's Table 1, the input of `cbfsweep train`: not stored; run "
            "`cbfsweep score`, then this is the table `cbfsweep dataset` writes."
        )
    caption = (
        f"The paper's Table 1, the input of `cbfsweep train`: the table `cbfsweep dataset "
        f"--top-k {k}` writes, ranked by the stored score ({source.effort})."
    )
    try:
        return stored_top_k(store, k, scenario_hash), caption
    except StoreError as exc:
        return pd.DataFrame(), f"{caption} {exc}."


def model_comparison(
    models: Sequence[tuple[Path, GainModel, Sequence[PredictedRun]]], effort: str = "ctrl_effort"
) -> pd.DataFrame:
    """Per model and radius: the predicted gains and how the simulated run went.

    ``score`` is the paper's score normalised among the compared models' runs at the same r_o
    (``effort``; 1 = least effort and closest tracking of them, 0 = not a good run): the models
    are compared in the loop (each file's leave-one-radius-out CV, ``metadata.cv``, is an error
    against the training table, not an outcome).
    """
    rows = []
    for path, model, runs in models:
        for prediction, result in runs:
            m = result.metrics
            rows.append(
                {
                    "model": model.kind,
                    "file": path.name,
                    "r_o": prediction.r_o,
                    "k1": prediction.k1,
                    "k2": prediction.k2,
                    "clipped": ", ".join(prediction.clipped),
                    "extrapolated": prediction.extrapolated,
                    "outcome": m.outcome,
                    "good_run": m.good_run,
                    "min_clearance": m.min_clearance,
                    effort: getattr(m, effort),
                    "track_sep": m.track_sep,
                }
            )
    table = pd.DataFrame(rows)
    if table.empty:
        return table
    table["score"] = score_frame(table.assign(scenario_hash=""), effort=effort)  # per r_o
    return table


def best_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per r_o: the best good run's gains and metrics, and the counts of each outcome.

    The best is the first by :func:`cbfsweep.results.score.best_first` (the ranking's tie-breaks).
    """
    rows = []
    for r_o, part in runs.groupby("r_o"):
        counts = part["status"].value_counts()
        good = part[part["status"] == "good"]
        order = best_first(good["score"], good["k1"], good["k2"], good["run_id"])
        best = good.iloc[order[0]] if len(order) else None
        rows.append(
            {
                "r_o": r_o,
                "k1": best["k1"] if best is not None else np.nan,
                "k2": best["k2"] if best is not None else np.nan,
                "score": best["score"] if best is not None else 0.0,
                "min_clearance": best["min_clearance"] if best is not None else np.nan,
                "ctrl_effort": best["ctrl_effort"] if best is not None else np.nan,
                "track_sep": best["track_sep"] if best is not None else np.nan,
                "runs": len(part),
                "good": int(counts.get("good", 0)),
                "collided": int(counts.get("collided", 0)),
                "stalled": int(counts.get("stalled", 0)),
                "failed": int(counts.get("failed", 0) + counts.get("diverged", 0)),
            }
        )
    return pd.DataFrame(rows)


def provenance_table(store: Store) -> pd.DataFrame:
    """The sweeps of the database with versions, machine, wall time and runs per second."""
    out = []
    for sweep in _records(store.query("provenance")):
        started, finished = sweep["started_at"], sweep["finished_at"]
        simulated = sweep["n_simulated"]
        wall = math.nan
        if started and finished:
            wall = (pd.Timestamp(finished) - pd.Timestamp(started)).total_seconds()
        packages, machine = sweep["packages_json"], sweep["machine"]
        versions = json.loads(packages) if packages else {}
        out.append(
            {
                "sweep": sweep["id"],
                "grid": sweep["grid_name"],
                "solver": sweep["solver"],
                "backend": sweep["backend"],
                "jobs": sweep["jobs"],
                "runs": sweep["n_runs"],
                "simulated": simulated,
                "wall_s": wall,
                "runs_per_s": simulated / wall if wall and wall > 0 and simulated else math.nan,
                "git": sweep["git_revision"] or "",
                "machine": machine if isinstance(machine, str) else str(machine),
                "versions": ", ".join(f"{k} {v}" for k, v in sorted(versions.items())),
                "started": started,
                "finished": finished or "(unfinished)",
            }
        )
    return pd.DataFrame(out)


def _records(frame: pd.DataFrame) -> list[dict[Hashable, Any]]:
    """The rows of a query's frame as dicts of Python values, SQL NULL as None (not NaN)."""
    return frame.astype(object).where(frame.notna(), None).to_dict("records")


VALIDATION_COLUMNS = (
    "r_o",
    "k1",
    "k2",
    "held_out",
    "outcome",
    "good_run",
    "metrics.min_clearance",
    "relative_score",
    "best_k1",
    "best_k2",
    "clipped",
    "extrapolated",
)


def validation_summary(table: pd.DataFrame | None) -> pd.DataFrame:
    """The columns of a ``cbfsweep validate --json`` table a reader needs."""
    if table is None or table.empty:
        return pd.DataFrame()
    cols = [c for c in VALIDATION_COLUMNS if c in table.columns]
    return table.loc[:, cols].rename(columns={"metrics.min_clearance": "min_clearance"})


def search_summary(table: pd.DataFrame | None) -> pd.DataFrame:
    """Per r_o and strategy: median simulations, mean and worst regret, median to 1 % / 5 %.

    Takes the per-search rows of ``cbfsweep compare-search`` (one row per r_o, strategy and
    seed; see :func:`read_search_table`).
    """
    if table is None or table.empty:
        return pd.DataFrame()
    aggregations: dict[str, tuple[str, str]] = {
        "searches": ("simulations", "size"),
        "simulations": ("simulations", "median"),
        "mean_regret": ("regret", "mean"),
        "worst_regret": ("regret", "max"),
    }
    for col in ("to_1pct", "to_5pct"):
        if col in table.columns:
            aggregations[f"median_{col}"] = (col, "median")
    return table.groupby(["r_o", "strategy"], sort=True).agg(**aggregations).reset_index()
