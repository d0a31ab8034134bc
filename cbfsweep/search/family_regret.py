"""A family's held-out runs and search answers scored against the runs known, or a grid.

:func:`loso_regret`: leave-one-scenario-out folds (``train --loso``) in a database without a
grid, each held-out run scored together with every run the database holds at its point and
radius; :func:`grid_partial` and :func:`grid_subset`: the same against a brute-force grid that
may be unfinished, on the (point, r_o) it completed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..exceptions import ConfigError, StoreError
from ..results.score import judged_runs, normalised_scores
from ..results.store import Store
from .offgrid import EFFORT, GRID_RUNS, at_radius, scored_with_grid

#: The columns of a leave-one-scenario-out fold that are not the point's features.
LOSO_COLUMNS = frozenset(
    {
        *("scenario_hash", "r_o", "k1", "k2", "outcome", "good_run", "min_clearance", "score"),
        *("grid_best", "best_k1", "best_k2", "regret", "score_gap", "grid_runs"),
    }
)


def _same_gains(runs: pd.DataFrame, k1: float, k2: float) -> npt.NDArray[np.bool_]:
    """Which of ``runs`` have the gains (κ1, κ2), to a relative 1e-9; shape (n,)."""
    same_k1 = np.isclose(runs["k1"].to_numpy(float), k1, rtol=1e-9)
    mask: npt.NDArray[np.bool_] = same_k1 & np.isclose(runs["k2"].to_numpy(float), k2, rtol=1e-9)
    return mask


def _fold_regret(store: Store, fold: Mapping[str, Any]) -> dict[str, Any]:
    """One fold scored together with every run the database holds at its point and radius."""
    key, r_o = str(fold["scenario_hash"]), float(fold["r_o"])
    pool = at_radius(judged_runs(store, scenario_hash=key), r_o)
    mine = _same_gains(pool, float(fold["k1"]), float(fold["k2"]))
    if not mine.any():
        raise StoreError(f"{key}, r_o {r_o:g}: the held-out run is not in {store.path}")
    scores = normalised_scores(
        pool[EFFORT].to_numpy(float),
        pool["track_sep"].to_numpy(float),
        pool["good_run"].to_numpy(bool),
    )
    best = float(scores.max())
    score = float(scores[int(np.argmax(mine))])
    return {
        "scenario_hash": key,
        **{k: v for k, v in fold.items() if k not in LOSO_COLUMNS},
        "r_o": r_o,
        "k1": float(fold["k1"]),
        "k2": float(fold["k2"]),
        "good_run": bool(fold["good_run"]),
        "known_runs": len(pool),
        "regret": 1.0 - score / best if best > 0 else math.nan,
    }


def loso_regret(folds: Sequence[Mapping[str, Any]], db: Path) -> dict[str, Any]:
    """Leave-one-scenario-out ``folds`` (``train --loso``'s ``loso_folds``) in ``db``, each
    held-out run scored together with every run the database holds at its point and radius.

    Returns:
        ``reference``, ``folds`` (each: ``scenario_hash``, its features, ``r_o, k1, k2``,
        ``good_run``, ``known_runs``, ``regret`` = 1 − score / best), ``runs``, ``good``,
        ``regret_mean``, ``regret_max``.

    Raises:
        StoreError: A held-out run the database lacks.
    """
    with Store.open(db, read_only=True) as store:
        rows = [_fold_regret(store, fold) for fold in folds]
    regrets = [r["regret"] for r in rows if not math.isnan(r["regret"])]
    return {
        "reference": "every run the database holds at the point and radius",
        "folds": rows,
        "runs": len(rows),
        "good": sum(r["good_run"] for r in rows),
        "regret_mean": float(np.mean(regrets)) if regrets else math.nan,
        "regret_max": float(np.max(regrets)) if regrets else math.nan,
    }


#: The keys of a search's answer (``build-dataset``'s ``per_search``) besides its features.
ANSWER_KEYS = frozenset(
    {
        *("r_o", "scenario_hash", "k1", "k2", "run_id", "score", "outcome", "found_good"),
        *("simulations", "new_runs", "stop_reason", "warm_from", "warm_k1", "warm_k2"),
    }
)


def _partial_row(
    search: Mapping[str, Any], fold: Mapping[str, Any], here: pd.DataFrame, at: pd.DataFrame
) -> dict[str, Any]:
    """One (point, r_o) of :func:`grid_partial`: the search's answer and the held-out run."""
    answer = here[here["run_id"] == search["run_id"]].iloc[0]
    predicted = here[_same_gains(here, float(fold["k1"]), float(fold["k2"]))].iloc[0]
    first = scored_with_grid(at, answer.to_dict())
    second = scored_with_grid(at, predicted.to_dict())
    return {
        **{k: v for k, v in search.items() if k not in ANSWER_KEYS},
        "r_o": float(search["r_o"]),
        "search_k1": search["k1"],
        "search_k2": search["k2"],
        "search_ratio": first["ratio"],
        "loso_k1": float(fold["k1"]),
        "loso_k2": float(fold["k2"]),
        "loso_good_run": bool(fold["good_run"]),
        "loso_regret_vs_grid": 1.0 - second["ratio"],
        "grid_best_k1": first["best_k1"],
        "grid_best_k2": first["best_k2"],
    }


def grid_partial(
    searches: Sequence[Mapping[str, Any]],
    folds: Sequence[Mapping[str, Any]],
    db: Path,
    grid_db: Path,
) -> dict[str, Any]:
    """The search's answers (``build-dataset``'s ``per_search``) and the held-out runs of
    ``folds``, each scored together with the brute-force grid of its (point, r_o) in
    ``grid_db``, at every (point, r_o) whose 196 grid runs are all there.

    Returns:
        ``searches_with_grid``, ``searches``, ``rows`` and the mean and least search ratio, the
        mean and largest LOSO regret against the grid (None without a complete grid).
    """
    held = {(str(f["scenario_hash"]), round(float(f["r_o"]), 9)): f for f in folds}
    rows = []
    with Store.open(db, read_only=True) as store, Store.open(grid_db, read_only=True) as grid:
        known = judged_runs(store)
        grid_runs = judged_runs(grid, grid_only=True)
        for search in searches:
            key, r_o = str(search["scenario_hash"]), float(search["r_o"])
            at = at_radius(grid_runs[grid_runs["scenario_hash"] == key], r_o)
            if len(at) != GRID_RUNS:
                continue
            here = at_radius(known[known["scenario_hash"] == key], r_o)
            rows.append(_partial_row(search, held[(key, round(r_o, 9))], here, at))
    ratios = [r["search_ratio"] for r in rows]
    regrets = [r["loso_regret_vs_grid"] for r in rows]
    return {
        "searches_with_grid": len(rows),
        "searches": len(searches),
        "rows": rows,
        "search_ratio_mean": float(np.mean(ratios)) if rows else None,
        "search_ratio_min": float(np.min(ratios)) if rows else None,
        "loso_regret_mean": float(np.mean(regrets)) if rows else None,
        "loso_regret_max": float(np.max(regrets)) if rows else None,
    }


def complete_points(grid_db: Path, radii: int) -> set[str]:
    """Scenario hashes with all ``radii`` × 196 grid runs in ``grid_db``."""
    if radii < 1:
        raise ConfigError(f"radii must be ≥ 1, got {radii}", field="radii", value=radii)
    with Store.open(grid_db, read_only=True) as grid:
        runs = judged_runs(grid, grid_only=True)
    counts = runs.groupby("scenario_hash").size()
    return set(counts[counts == radii * GRID_RUNS].index)


def grid_subset(table: pd.DataFrame, grid_db: Path, radii: int) -> tuple[pd.DataFrame, int]:
    """``table``'s rows at the points whose brute-force grid is complete in ``grid_db``, and
    the count of those points."""
    keep = complete_points(grid_db, radii)
    return table[table["scenario_hash"].isin(keep)].reset_index(drop=True), len(keep)


__all__ = [
    "ANSWER_KEYS",
    "LOSO_COLUMNS",
    "complete_points",
    "grid_partial",
    "grid_subset",
    "loso_regret",
]
