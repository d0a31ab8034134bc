"""The one ranking of runs, best first: score descending, then κ1, κ2 and run_id ascending.

Stated twice, in Python (:func:`best_first`, :func:`rank_runs`) and in SQL
(``sql/queries/ranked_runs.sql``, read by :func:`judged_runs`); ``tests/test_ranking.py`` holds
the twins equal on a real database. :func:`ranked_runs` is the stored ranking of the grid runs.
"""

from __future__ import annotations

import logging

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..exceptions import ConfigError, StoreError
from .outcome import (
    HELD_OUT_SWEEP_PREFIX,
    SAMPLE_SWEEP_PREFIX,
    SEARCH_SWEEP_PREFIX,
    ResultsStore,
    good_mask,
)

logger = logging.getLogger(__name__)

#: Obstacle radii closer than this [m] are the same radius (runs query, oracle, validation).
RADIUS_TOLERANCE = 1e-9
#: The ranking of runs within one group, best first: (column, ascending) pairs. Score
#: descending, then the smaller κ1, then the smaller κ2 (the gentler filter), then run_id, so
#: the order never depends on insertion order. ``sql/queries/ranked_runs.sql`` is its SQL twin.
RANK_ORDER = (("score", False), ("k1", True), ("k2", True), ("run_id", True))
#: Columns that identify one group of runs under ``normalise="scenario"``.
GROUP_COLUMNS = ("scenario_hash", "r_o")


def best_first(
    score: npt.ArrayLike, k1: npt.ArrayLike, k2: npt.ArrayLike, run_id: npt.ArrayLike
) -> npt.NDArray[np.intp]:
    """Indices of runs (one group), best first by :data:`RANK_ORDER`; full ties keep order.

    Args:
        score: Score of each run, shape (n,).
        k1: κ1 of each run [1/s], shape (n,).
        k2: κ2 of each run [1/s²], shape (n,).
        run_id: Run id of each run, shape (n,).
    """
    columns = {
        "score": np.asarray(score, dtype=float),
        "k1": np.asarray(k1, dtype=float),
        "k2": np.asarray(k2, dtype=float),
        "run_id": np.asarray(run_id, dtype=str),
    }
    keys = []
    for name, ascending in RANK_ORDER:
        values = columns[name]
        if not ascending:
            values = -values
        keys.append(values)
    return np.lexsort(keys[::-1])  # np.lexsort sorts by its last key first; it is stable


def rank_runs(runs: pd.DataFrame, score: str = "score") -> pd.DataFrame:
    """The good runs with a positive ``score`` of each group, best first, with their ``rank``.

    The Python twin of ``sql/queries/ranked_runs.sql``: groups are (scenario_hash, r_o) (the
    :data:`GROUP_COLUMNS` that ``runs`` has), the order :data:`RANK_ORDER`, rank 1 the best.

    Args:
        runs: Columns run_id, status, good_run, k1, k2, ``score`` and the group columns.
        score: The score column to rank by.

    Returns:
        The ranked rows (a copy; the other runs left out) sorted by group then rank, with an
        ``int`` column ``rank``.
    """
    ranked = runs[good_mask(runs) & (runs[score].fillna(0.0) > 0)]
    order = best_first(ranked[score], ranked["k1"], ranked["k2"], ranked["run_id"])
    ranked = ranked.iloc[order]
    keys = [c for c in GROUP_COLUMNS if c in ranked.columns]
    if keys:
        ranked = ranked.sort_values(keys, kind="stable")
        rank = ranked.groupby(keys, sort=False).cumcount() + 1
    else:
        rank = pd.Series(np.arange(1, len(ranked) + 1), index=ranked.index)
    return ranked.assign(rank=rank.astype(int)).reset_index(drop=True)


def judged_runs(
    store: ResultsStore,
    *,
    scenario_hash: str | None = None,
    grid_only: bool = False,
    ranked_only: bool = False,
    rank_max: int | None = None,
) -> pd.DataFrame:
    """Runs with ``good_run``, ``grid_run`` (bool), their stored ``score`` and ``rank``.

    The one query of the rules (``sql/queries/ranked_runs.sql``, the SQL twin of
    :func:`good_mask`, :func:`grid_run_ids` and :func:`rank_runs`). ``rank`` is NaN for a run
    that is not ranked; ``score`` NaN for a run with no stored score.

    Args:
        store: A results database.
        scenario_hash: One scenario (``None``: every one).
        grid_only: Only the grid runs.
        ranked_only: Only the ranked runs (good, with a positive stored score).
        rank_max: Only ranks 1..rank_max (implies ``ranked_only``).
    """
    if rank_max is not None and (isinstance(rank_max, bool) or rank_max < 1):
        raise ConfigError(f"rank_max must be at least 1, got {rank_max}")
    frame = store.query(
        "ranked_runs",
        {
            "scenario_hash": scenario_hash,
            "grid_only": int(grid_only),
            "ranked_only": int(ranked_only or rank_max is not None),
            "rank_max": rank_max,
            "search_prefix": SEARCH_SWEEP_PREFIX,
            "held_out_prefix": HELD_OUT_SWEEP_PREFIX,
            "sample_prefix": SAMPLE_SWEEP_PREFIX,
        },
    )
    for column in ("good_run", "grid_run"):
        frame[column] = frame[column].fillna(0).astype(bool)
    return frame


def scoring_inputs(store: ResultsStore) -> pd.DataFrame:
    """Every run with the columns the score needs (:func:`judged_runs` of every run)."""
    return judged_runs(store)


def grid_gain_range(store: ResultsStore, scenario_hash: str | None = None) -> tuple[float, float]:
    """(κ_min, κ_max) over both gains of the grid runs (of one scenario, or of all).

    Raises:
        StoreError: No grid run (of that scenario).
    """
    runs = judged_runs(store, scenario_hash=scenario_hash, grid_only=True)
    if runs.empty:
        which = f"scenario {scenario_hash}" if scenario_hash else "the database"
        raise StoreError(f"{which} has no grid runs, so no gain range")
    gains = runs[["k1", "k2"]].to_numpy(float)
    return float(gains.min()), float(gains.max())


def ranked_runs(
    store: ResultsStore, rank_max: int | None = None, scenario_hash: str | None = None
) -> pd.DataFrame:
    """Good scored grid runs per (scenario_hash, r_o), best first, with their ``rank`` (1 = best).

    The stored ranking: :data:`RANK_ORDER` over the stored scores of the grid runs
    (:func:`judged_runs`; the same order as :func:`rank_runs`). ``rank_max`` keeps ranks
    1..rank_max (the training table of ``cbfsweep dataset --top-k``), ``scenario_hash`` one
    scenario.
    """
    frame = judged_runs(
        store, scenario_hash=scenario_hash, grid_only=True, ranked_only=True, rank_max=rank_max
    )
    frame["rank"] = frame["rank"].astype(int)
    return frame.reset_index(drop=True)
