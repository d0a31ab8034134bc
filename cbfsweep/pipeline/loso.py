"""Leave-one-scenario-out of a family table, every held-out prediction simulated (``--loso``).

For each scenario point of the table (its ``scenario_hash``, all its r_o rows), a model is
fitted on the other points (:class:`~cbfsweep.pipeline.cross_validation.FitSettings`), the
point's gains are predicted at each of its radii from its stored scenario's features, clipped
and simulated in that scenario as held-out runs (:mod:`cbfsweep.pipeline.held_out`), and each
run is scored together with the point's grid runs of that radius (:func:`normalised_scores`,
minima over their good runs).
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
import pandas as pd

from ..core.config import RunSpec
from ..core.simulate import Metrics
from ..exceptions import ConfigError, ModelError
from ..results.score import RADIUS_TOLERANCE, judged_runs, normalised_scores
from ..results.store import Store
from .cross_validation import FitSettings
from .held_out import HeldOut, held_out_sweep, simulate_held_out
from .scenario_features import scenario_feature_values
from .surrogate import feature_table, fit_model, table_features

logger = logging.getLogger(__name__)


def leave_one_scenario_out(
    table: pd.DataFrame,
    store: Store,
    fit: FitSettings | None = None,
    held_out: HeldOut | None = None,
    *,
    sweep: str | None = None,
) -> pd.DataFrame:
    """Leave-one-scenario-out on a family table, every held-out prediction simulated.

    Args:
        table: A family training table: r_o, feature columns, ``scenario_hash``, k1, k2,
            score, rank (:func:`cbfsweep.pipeline.surrogate.feature_table`).
        store: The database of the family's runs (opened for writing).
        fit: The model fitted in each fold (default: the paper's MLP).
        held_out: Clipping range, solver, jobs and effort of the held-out runs.
        sweep: Name of the held-out sweep (default ``validate:<kind>:loso``; a rerun simulates
            nothing).

    Returns:
        One row per (held-out point, radius): ``scenario_hash``, the point's features,
        ``r_o``, the gains ``k1, k2``, ``outcome``, ``good_run``, ``min_clearance``, ``score``
        (the run's, among the grid runs), ``grid_best`` and its gains ``best_k1, best_k2``,
        ``regret`` = 1 − score / grid_best (the search's regret, docs/search.md; NaN without a
        good grid run), ``score_gap`` = grid_best − score, ``grid_runs``.

    Raises:
        ConfigError: No ``scenario_hash`` column, fewer than two scenario points, a point whose
            scenario the database lacks, or whose stored features differ from the table's.
        CbfsweepError: A run failed.
    """
    fit = fit if fit is not None else FitSettings()
    held_out = held_out if held_out is not None else HeldOut()
    features, table, points = _points(table, store)
    sweep = sweep or f"{held_out_sweep(fit.kind)}:loso"
    rows = []
    for number, key in enumerate(points, start=1):
        logger.info("leave-one-scenario-out: point %d/%d (%s)", number, len(points), key)
        rows.extend(_fold(table, store, key, features, fit, held_out, sweep))
    return pd.DataFrame(rows)


def _points(table: pd.DataFrame, store: Store) -> tuple[tuple[str, ...], pd.DataFrame, list[str]]:
    """The table's features, the table on them, and its scenario points, all in ``store``."""
    features = table_features(table)
    if "scenario_hash" not in table.columns:
        raise ConfigError(
            "leave-one-scenario-out needs a family table with a scenario_hash column "
            "(cbfsweep dataset of a grid with scenario axes)"
        )
    table = feature_table(table, features)
    points = list(dict.fromkeys(table["scenario_hash"]))
    if len(points) < 2:
        raise ConfigError(
            f"leave-one-scenario-out needs at least two scenario points, the table has "
            f"{len(points)}"
        )
    known = set(store.query("scenario_hashes", {})["scenario_hash"])
    absent = [key for key in points if key not in known]
    if absent:
        raise ConfigError(
            f"the database has no runs of the table's scenario(s) {', '.join(absent)}: give the "
            "{db} the family was swept into",
            inputs=("db",),
        )
    return features, table, points


def _fold(
    table: pd.DataFrame,
    store: Store,
    key: str,
    features: tuple[str, ...],
    fit: FitSettings,
    held_out: HeldOut,
    sweep: str,
) -> list[dict[str, Any]]:
    """The rows of one held-out point ``key``: fit without it, predict, simulate, score."""
    held = table[table["scenario_hash"] == key]
    scenario = store.scenario(key)
    values = scenario_feature_values(scenario, features[1:])
    for name, value in values.items():
        listed = held[name].to_numpy(float)
        if not np.allclose(listed, value, rtol=1e-9, atol=1e-12):
            raise ConfigError(
                f"scenario {key}: the table gives {name} = {listed[0]:g}, its stored "
                f"scenario {value:g}"
            )
    model = fit_model(
        table[table["scenario_hash"] != key], fit, gain_range=held_out.gain_range, features=features
    )
    radii = sorted(set(held["r_o"].to_numpy(float)))
    X = np.array([[r_o, *values.values()] for r_o in radii])
    gains = held_out.clip(model.predict_raw(X)[0])
    if np.isnan(gains).any():
        raise ModelError(f"the {fit.kind} model predicts NaN gains at scenario {key}")
    specs = [
        RunSpec(float(r_o), float(k1), float(k2))
        for r_o, (k1, k2) in zip(radii, gains, strict=True)
    ]
    metrics = simulate_held_out(
        store, scenario, specs, sweep=sweep, solver=held_out.solver, jobs=held_out.jobs
    )
    grid = judged_runs(store, scenario_hash=key, grid_only=True)
    return [
        {"scenario_hash": key, **values, **_scored_against(spec, m, grid, held_out.effort)}
        for spec, m in zip(specs, metrics, strict=True)
    ]


def _scored_against(spec: RunSpec, m: Metrics, grid: pd.DataFrame, effort: str) -> dict[str, Any]:
    """One run scored together with the grid runs of its radius (a LOSO row, less the point)."""
    group = grid[np.isclose(grid["r_o"].to_numpy(float), spec.r_o, rtol=0, atol=RADIUS_TOLERANCE)]
    good = group["good_run"].to_numpy(bool)
    scores = normalised_scores(
        np.append(group[effort].to_numpy(float), getattr(m, effort)),
        np.append(group["track_sep"].to_numpy(float), m.track_sep),
        np.append(good, m.good_run),
    )
    grid_scores = scores[:-1]
    if good.any():
        best = int(np.argmax(grid_scores))
        grid_best = float(grid_scores[best])
        best_k1, best_k2 = float(group["k1"].iloc[best]), float(group["k2"].iloc[best])
        regret = 1.0 - float(scores[-1]) / grid_best
    else:
        grid_best, best_k1, best_k2, regret = 0.0, math.nan, math.nan, math.nan
    return {
        "r_o": spec.r_o,
        "k1": spec.k1,
        "k2": spec.k2,
        "outcome": m.outcome,
        "good_run": m.good_run,
        "min_clearance": m.min_clearance,
        "score": float(scores[-1]),
        "grid_best": grid_best,
        "best_k1": best_k1,
        "best_k2": best_k2,
        "regret": regret,
        "score_gap": grid_best - float(scores[-1]),
        "grid_runs": len(group),
    }


def loso_summary(folds: pd.DataFrame) -> dict[str, float]:
    """Points, runs, good runs, and the mean and worst regret of leave-one-scenario-out."""
    regret = folds["regret"].astype(float)
    return {
        "points": int(folds["scenario_hash"].nunique()),
        "runs": len(folds),
        "good": int(folds["good_run"].sum()),
        "good_fraction": float(folds["good_run"].mean()),
        "regret_mean": float(regret.mean()),
        "regret_max": float(regret.max()),
        "score_gap_mean": float(folds["score_gap"].mean()),
    }


__all__ = ["leave_one_scenario_out", "loso_summary"]
