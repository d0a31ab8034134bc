"""The paper's normalised score of a run (see docs/scoring.md).

score = good_run × (½ · E_min / E + ½ · T_min / T)

with E the control effort (``ctrl_effort`` by default, or ``ctrl_effort_dyn``), T the tracking
separation ``track_sep``, and E_min, T_min their minima over the *good* runs of the same group:
the same scenario and r_o (``normalise="scenario"``, the paper's Algorithm 1 re-scores "this and
all previous runs" of one scenario) or all runs (``normalise="global"``). A good run scores in
(0, 1]; 1 means it is the least-effort and the closest-tracking run of its group at once.
Runs that collided, stalled, diverged or failed score 0.

What counts as a good (and safe) run or a grid run is :mod:`cbfsweep.results.outcome`, the one
ranking :mod:`cbfsweep.results.ranking`; their names are importable from here too.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..exceptions import ConfigError, StoreError
from .outcome import (
    HELD_OUT_SWEEP_PREFIX,
    SAFETIES,
    SAMPLE_SWEEP_PREFIX,
    SEARCH_SWEEP_PREFIX,
    GridStore,
    ResultsStore,
    check_margin,
    check_safety,
    clearance,
    good_mask,
    grid_run_ids,
    is_grid_sweep,
    outcome_counts,
    safe_mask,
)
from .ranking import (
    GROUP_COLUMNS,
    RADIUS_TOLERANCE,
    RANK_ORDER,
    best_first,
    grid_gain_range,
    judged_runs,
    rank_runs,
    ranked_runs,
)

logger = logging.getLogger(__name__)

EFFORTS = ("ctrl_effort", "ctrl_effort_dyn")
NORMALISATIONS = ("scenario", "global")

Array = npt.NDArray[np.float64]


def check_effort(effort: str) -> str:
    """``effort`` if it is one of :data:`EFFORTS`; else a :class:`ConfigError` naming them."""
    if effort not in EFFORTS:
        raise ConfigError(f"effort must be one of {', '.join(EFFORTS)}, got {effort!r}")
    return effort


def normalised_scores(effort: Array, track_sep: Array, good: npt.NDArray[np.bool_]) -> Array:
    """Scores of one group of runs, shape (n,) -> (n,).

    Args:
        effort: Control effort of each run [N·m·s].
        track_sep: Cumulative separation from the path of each run [m·s].
        good: Whether each run is a good run.

    Returns:
        0 for runs that are not good (and for all runs when none is good), else
        0.5·min(effort[good])/effort + 0.5·min(track_sep[good])/track_sep.
    """
    effort = np.asarray(effort, dtype=float)
    track_sep = np.asarray(track_sep, dtype=float)
    good = np.asarray(good, dtype=bool) & np.isfinite(effort) & np.isfinite(track_sep)
    out = np.zeros(effort.shape)
    if not good.any():
        return out
    e_min = effort[good].min()
    t_min = track_sep[good].min()
    with np.errstate(divide="ignore", invalid="ignore"):
        e_term = np.where(effort[good] > 0, e_min / effort[good], 1.0)
        t_term = np.where(track_sep[good] > 0, t_min / track_sep[good], 1.0)
    out[good] = 0.5 * e_term + 0.5 * t_term
    return out


def score_frame(
    runs: pd.DataFrame,
    effort: str = "ctrl_effort",
    normalise: str = "scenario",
    safety: str = "ee",
    margin: float = 0.0,
) -> pd.Series:
    """Score every row of a runs table (columns: good_run, track_sep, ``effort``, r_o, ...).

    A run counts as good when ``good_run``, it passes :func:`safe_mask` of ``safety`` and,
    with ``margin`` > 0, its :func:`clearance` under ``safety`` is at least ``margin`` [m].
    Returns a float Series aligned with ``runs.index``.
    """
    check_effort(effort)
    if normalise not in NORMALISATIONS:
        raise ConfigError(
            f"normalise must be one of {', '.join(NORMALISATIONS)}, got {normalise!r}"
        )
    scores = pd.Series(0.0, index=runs.index, dtype=float)
    if runs.empty:
        return scores
    good = runs["good_run"].fillna(False).astype(bool)
    if safety != "ee":
        good = good & safe_mask(runs, safety)
    if check_margin(margin) > 0.0:
        good = good & (clearance(runs, safety) >= margin).fillna(False).astype(bool)
    if normalise == "global":
        groups = [runs.index]
    else:
        keys = [c for c in GROUP_COLUMNS if c in runs.columns]
        groups = [idx for _, idx in runs.groupby(keys, sort=False).groups.items()]
    for idx in groups:
        part = runs.loc[idx]
        scores.loc[idx] = normalised_scores(
            part[effort].to_numpy(float),
            part["track_sep"].to_numpy(float),
            good.loc[idx].to_numpy(bool),
        )
    return scores


# --- the scores table of a results database -------------------------------------------------


class WritableStore(ResultsStore, Protocol):
    """What :func:`write_scores` needs: also the replacement of the scores
    (``Store.replace_scores``)."""

    def replace_scores(self, rows_of: Callable[[], Sequence[Sequence[Any]]]) -> int: ...


@dataclass(frozen=True)
class ScoreSummary:
    """What ``cbfsweep score`` did.

    Attributes:
        runs: Runs scored (every row of ``runs``).
        good: Runs with a positive score.
        effort: Effort column the score used.
        normalise: Scope of the minima, ``scenario`` or ``global``.
        scored_at: UTC time stamp written with every row (ISO 8601).
        safety: Which collision makes a run not good (:data:`SAFETIES`).
        margin: The clearance a good run needs [m] (0: none).
    """

    runs: int
    good: int
    effort: str
    normalise: str
    scored_at: str
    safety: str = "ee"
    margin: float = 0.0


def scoring_inputs(store: ResultsStore) -> pd.DataFrame:
    """Every run with the columns the score needs (:func:`judged_runs` of every run)."""
    return judged_runs(store)


def write_scores(
    store: WritableStore,
    effort: str = "ctrl_effort",
    normalise: str = "scenario",
    safety: str = "ee",
    margin: float = 0.0,
) -> ScoreSummary:
    """Score every run of ``store`` and replace the contents of ``scores`` in one transaction.

    Raises:
        ConfigError: ``effort`` or ``normalise`` is not one of the known choices.
        StoreError: The database has no runs or cannot be written.
    """
    rows: list[tuple[Any, ...]] = []
    good = 0

    def score_rows() -> list[tuple[Any, ...]]:
        # read inside the write: an older schema is upgraded first, and a refusal rolls it back
        nonlocal good
        runs = scoring_inputs(store)
        if runs.empty:
            raise StoreError("the database has no runs to score; run `cbfsweep run` first")
        scores = score_frame(runs, effort=effort, normalise=normalise, safety=safety, margin=margin)
        scored_at = datetime.now(UTC).isoformat(timespec="seconds")
        rows.extend(
            (run_id, float(score), effort, normalise, scored_at, safety, float(margin))
            for run_id, score in zip(runs["run_id"], scores, strict=True)
        )
        good = int((scores > 0).sum())
        return rows

    store.replace_scores(score_rows)
    scored_at = rows[0][4]
    logger.info(
        "scored %d runs (%d good) with %s, normalise=%s", len(rows), good, effort, normalise
    )
    return ScoreSummary(len(rows), good, effort, normalise, scored_at, safety, float(margin))


# --- how much the effort definition changes the ranking -------------------------------------


def ranking_agreement(runs: pd.DataFrame, k: int = 5) -> pd.DataFrame:
    """Compare the rankings under ``ctrl_effort`` and ``ctrl_effort_dyn``, per r_o.

    Args:
        runs: A runs table (see :func:`score_frame`) with both effort columns and ``k1``, ``k2``.
        k: Size of the top set compared.

    Returns:
        One row per (scenario_hash, r_o) with ``good`` (number of good runs), ``kendall_tau``
        (Kendall's τ-b between the two scores over the good runs; NaN with fewer than 2),
        ``top_k_overlap`` (runs in both top-k sets, 0..k), ``same_best`` and the best
        ``(k1, k2)`` under each effort.
    """
    from scipy.stats import kendalltau  # scipy.stats takes 1.6 s to import: only here

    if k < 1:
        raise ConfigError(f"k must be at least 1, got {k}")
    total = score_frame(runs, effort="ctrl_effort")
    dyn = score_frame(runs, effort="ctrl_effort_dyn")
    keys = [c for c in GROUP_COLUMNS if c in runs.columns]
    rows = []
    for key, idx in runs.groupby(keys, sort=True).groups.items():
        part = runs.loc[idx]
        good = part["good_run"].fillna(False).astype(bool).to_numpy()
        a = total.loc[idx].to_numpy()[good]
        b = dyn.loc[idx].to_numpy()[good]
        gains = part[["k1", "k2"]].to_numpy(float)[good]
        run_ids = part["run_id"].to_numpy(str)[good] if "run_id" in part else np.zeros(len(a))
        tau = float(kendalltau(a, b).statistic) if len(a) >= 2 else math.nan
        order_a = _rank_order(a, gains, run_ids)
        order_b = _rank_order(b, gains, run_ids)
        top = min(k, len(a))
        overlap = len(set(order_a[:top]) & set(order_b[:top]))
        key_tuple = key if isinstance(key, tuple) else (key,)
        best_a = gains[order_a[0]] if len(a) else (math.nan, math.nan)
        best_b = gains[order_b[0]] if len(b) else (math.nan, math.nan)
        rows.append(
            {
                **dict(zip(keys, key_tuple, strict=True)),
                "good": int(good.sum()),
                "kendall_tau": tau,
                "top_k_overlap": overlap,
                "same_best": bool(len(a)) and order_a[0] == order_b[0],
                "best_k1": float(best_a[0]),
                "best_k2": float(best_a[1]),
                "best_k1_dyn": float(best_b[0]),
                "best_k2_dyn": float(best_b[1]),
            }
        )
    return pd.DataFrame(rows)


def _rank_order(score: Array, gains: Array, run_ids: npt.ArrayLike) -> list[int]:
    """Indices best first (:func:`best_first`)."""
    return [int(i) for i in best_first(score, gains[:, 0], gains[:, 1], run_ids)]


__all__ = [
    "EFFORTS",
    "GROUP_COLUMNS",
    "HELD_OUT_SWEEP_PREFIX",
    "NORMALISATIONS",
    "RADIUS_TOLERANCE",
    "RANK_ORDER",
    "SAFETIES",
    "SAMPLE_SWEEP_PREFIX",
    "SEARCH_SWEEP_PREFIX",
    "GridStore",
    "ResultsStore",
    "ScoreSummary",
    "WritableStore",
    "best_first",
    "check_effort",
    "check_margin",
    "check_safety",
    "clearance",
    "good_mask",
    "grid_gain_range",
    "grid_run_ids",
    "is_grid_sweep",
    "judged_runs",
    "normalised_scores",
    "outcome_counts",
    "rank_runs",
    "ranked_runs",
    "ranking_agreement",
    "safe_mask",
    "score_frame",
    "scoring_inputs",
    "write_scores",
]
