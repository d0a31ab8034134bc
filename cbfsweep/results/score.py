"""The paper's normalised score of a run (see docs/scoring.md).

score = good_run × (½ · E_min / E + ½ · T_min / T)

with E the control effort (``ctrl_effort`` by default, or ``ctrl_effort_dyn``), T the tracking
separation ``track_sep``, and E_min, T_min their minima over the *good* runs of the same group:
the same scenario and r_o (``normalise="scenario"``, the paper's Algorithm 1 re-scores "this and
all previous runs" of one scenario) or all runs (``normalise="global"``). A good run scores in
(0, 1]; 1 means it is the least-effort and the closest-tracking run of its group at once.
Runs that collided, stalled, diverged or failed score 0.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..exceptions import ConfigError, StoreError

logger = logging.getLogger(__name__)

#: A sweep whose grid name starts with this was recorded by a search (``search:<strategy>``).
SEARCH_SWEEP_PREFIX = "search:"
#: A sweep whose grid name starts with this holds held-out validation runs
#: (``validate:<model>``); they never enter a training table.
HELD_OUT_SWEEP_PREFIX = "validate:"
#: A sweep whose grid name starts with this holds the runs of sampled plants
#: (``sample:<grid>``, ``cbfsweep run --samples``); they are samples of the robust score
#: (:mod:`cbfsweep.results.robust`), never grid runs of a training table.
SAMPLE_SWEEP_PREFIX = "sample:"

#: Obstacle radii closer than this [m] are the same radius (runs query, oracle, validation).
RADIUS_TOLERANCE = 1e-9
#: The ranking of runs within one group, best first: (column, ascending) pairs. Score
#: descending, then the smaller κ1, then the smaller κ2 (the gentler filter), then run_id, so
#: the order never depends on insertion order. ``sql/queries/ranked_runs.sql`` is its SQL twin.
RANK_ORDER = (("score", False), ("k1", True), ("k2", True), ("run_id", True))

EFFORTS = ("ctrl_effort", "ctrl_effort_dyn")
NORMALISATIONS = ("scenario", "global")
#: Columns that identify one group of runs under ``normalise="scenario"``.
GROUP_COLUMNS = ("scenario_hash", "r_o")

Array = npt.NDArray[np.float64]


def check_effort(effort: str) -> str:
    """``effort`` if it is one of :data:`EFFORTS`; else a :class:`ConfigError` naming them."""
    if effort not in EFFORTS:
        raise ConfigError(f"effort must be one of {', '.join(EFFORTS)}, got {effort!r}")
    return effort


#: Which collision makes a run not good: the end-effector sphere's (the paper's), any body
#: sphere's (``collided_arm``), or the URDF collision meshes' (``min_clearance_mesh`` < 0).
SAFETIES = ("ee", "arm", "mesh")


def check_safety(safety: str) -> str:
    """``safety`` if it is one of :data:`SAFETIES`; else a :class:`ConfigError` naming them."""
    if safety not in SAFETIES:
        raise ConfigError(f"safety must be one of {', '.join(SAFETIES)}, got {safety!r}")
    return safety


def safe_mask(runs: pd.DataFrame, safety: str = "ee") -> pd.Series:
    """Which runs pass the collision check of ``safety`` (on top of :func:`good_mask`).

    ``ee``: every run (``good_run`` already holds the end effector's); ``arm``: no body sphere
    collided; ``mesh``: the protected meshes stayed out of every obstacle at every sample.

    Raises:
        ConfigError: ``mesh`` or ``arm`` for runs that lack the metric (stored by a version
            before the whole-arm metrics, or a robot without a builtin sphere model).
    """
    check_safety(safety)
    if safety == "ee":
        return pd.Series(True, index=runs.index)
    column = "collided_arm" if safety == "arm" else "min_clearance_mesh"
    values = runs[column] if column in runs.columns else pd.Series(np.nan, index=runs.index)
    measured = runs["status"].isin(("good", "collided", "stalled"))
    missing = int((measured & values.isna()).sum())
    if missing:
        raise ConfigError(
            f"{{safety}} {safety} needs {column}, which {missing} runs lack (stored before the "
            "whole-arm metrics, or a robot without a builtin sphere model); rerun them or use "
            "{safety} ee",
            field="safety",
            value=safety,
        )
    if safety == "arm":
        return ~values.astype("boolean").fillna(True).astype(bool)
    return pd.to_numeric(values, errors="coerce").fillna(-1.0) >= 0.0


def clearance(runs: pd.DataFrame, safety: str = "ee") -> pd.Series:
    """Each run's minimum clearance [m] under ``safety``: the end-effector sphere's
    (``min_clearance``), the least of it and every body sphere's (``arm``), or the meshes'
    (``mesh``); NaN where a run has no such metric (a failed run)."""
    check_safety(safety)
    ee = pd.to_numeric(runs["min_clearance"], errors="coerce").astype(float)
    if safety == "ee":
        return ee
    if safety == "arm":
        arm = runs["min_clearance_arm"] if "min_clearance_arm" in runs.columns else ee
        return pd.Series(np.fmin(ee, pd.to_numeric(arm, errors="coerce")), index=runs.index)
    mesh = runs["min_clearance_mesh"] if "min_clearance_mesh" in runs.columns else np.nan
    return pd.to_numeric(pd.Series(mesh, index=runs.index), errors="coerce").astype(float)


def check_margin(margin: float) -> float:
    """``margin`` [m] if it is a finite number >= 0; else a :class:`ConfigError`."""
    if isinstance(margin, bool) or not isinstance(margin, int | float):
        raise ConfigError(f"{{margin}} must be a number [m], got {margin!r}", field="margin")
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ConfigError(
            f"{{margin}} must be finite and >= 0 [m], got {margin!r}", field="margin", value=margin
        )
    return float(margin)


def good_mask(runs: pd.DataFrame) -> pd.Series:
    """Which stored runs are good runs: status ``good`` and ``good_run`` true (NULL: false).

    The rule for a stored run everywhere (scores, ranking, search, oracle); its SQL twin is the
    ``good_run`` column of ``sql/queries/ranked_runs.sql``. For a run that has metrics it
    equals the simulator's own :attr:`cbfsweep.core.simulate.Metrics.good_run`.
    """
    good_run = runs["good_run"].astype("boolean").fillna(False).astype(bool)
    return (runs["status"] == "good") & good_run


def is_grid_sweep(grid_name: str) -> bool:
    """Whether a sweep named ``grid_name`` is a grid sweep (``cbfsweep run``).

    Sweeps a search recorded (:data:`SEARCH_SWEEP_PREFIX`), held-out validation sweeps
    (:data:`HELD_OUT_SWEEP_PREFIX`) and the sweeps of sampled plants
    (:data:`SAMPLE_SWEEP_PREFIX`) are not. A *grid run* is a run that at least one grid
    sweep holds (``sweep_runs``); the ``grid_run`` column of ``sql/queries/ranked_runs.sql``
    is the SQL twin of :func:`grid_run_ids`.
    """
    name = str(grid_name)
    prefixes = (SEARCH_SWEEP_PREFIX, HELD_OUT_SWEEP_PREFIX, SAMPLE_SWEEP_PREFIX)
    return not name.startswith(prefixes)


def grid_run_ids(store: GridStore) -> frozenset[str]:
    """The run ids of every grid run of ``store`` (see :func:`is_grid_sweep`)."""
    sweeps = store.sweeps_frame()
    ids: set[str] = set()
    for sweep_id, name in zip(sweeps["id"], sweeps["grid_name"], strict=True):
        if is_grid_sweep(name):
            ids.update(map(str, store.runs_frame(sweep_id=int(sweep_id))["run_id"]))
    return frozenset(ids)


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


class ResultsStore(Protocol):
    """What scoring needs of a results database (``cbfsweep.results.store.Store`` provides it)."""

    def query(self, name: str, params: Mapping[str, Any] | None = None) -> pd.DataFrame: ...


class WritableStore(ResultsStore, Protocol):
    """What :func:`write_scores` needs: also the replacement of the scores
    (``Store.replace_scores``)."""

    def replace_scores(self, rows_of: Callable[[], Sequence[Sequence[Any]]]) -> int: ...


class GridStore(Protocol):
    """What :func:`grid_run_ids` needs of a results database."""

    def sweeps_frame(self) -> pd.DataFrame: ...

    def runs_frame(self, *, sweep_id: int | None = None) -> pd.DataFrame: ...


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


def outcome_counts(store: ResultsStore) -> pd.DataFrame:
    """Per scenario and r_o: runs, good, collided, stalled, diverged, failed."""
    return store.query("outcome_counts", {})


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
