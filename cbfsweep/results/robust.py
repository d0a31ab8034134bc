"""The robust score of a gain pair over sampled plants (``cbfsweep score --robust``).

A sampled sweep (:mod:`cbfsweep.pipeline.samples`) runs every gain pair of a scenario on the
same N sampled plants. Per (nominal scenario, r_o, κ1, κ2), over its N sample runs:

- a sample is *safe* when it was measured to the end (status good, collided or stalled: a
  diverged or failed sample is not safe), it passes the collision check of ``safety``
  (:func:`~cbfsweep.results.score.safe_mask`, and no end-effector collision) and its
  clearance (:func:`~cbfsweep.results.score.clearance`) is at least ``margin``;
- a sample is *good* when it is safe and a good run (it reached its goal);
- ``safe_fraction``, ``good_fraction``: the fractions of the N samples;
- ``worst_clearance``: the least clearance of the measured samples [m];
  ``cvar_clearance``: the mean of its ⌈level · n⌉ least (the CVaR at ``cvar_level``);
- ``mean_effort``, ``mean_track_sep``: the means over the measured samples.

The pair is *robust-safe* when at most a fraction ``alpha`` of its samples is not safe and it
has every sample its group has (pairs compared on fewer draws are not compared); it is
*robust-good* when it is robust-safe and its run in the nominal plant is good (a good run,
safe under ``safety`` and with clearance ≥ ``margin``). Its score is the paper's normalised
score (:func:`~cbfsweep.results.score.normalised_scores`) of (mean effort, mean tracking
separation) among the robust-good pairs of the same (scenario, r_o), and 0 unless robust-good.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Protocol

import numpy as np
import pandas as pd

from ..exceptions import ConfigError, StoreError
from .score import (
    check_effort,
    check_margin,
    check_safety,
    clearance,
    good_mask,
    judged_runs,
    normalised_scores,
    safe_mask,
)

logger = logging.getLogger(__name__)

#: The columns of a robust table, in order (those of ``robust_scores`` but the settings).
ROBUST_COLUMNS = (
    "scenario_hash",
    "r_o",
    "k1",
    "k2",
    "nominal_run_id",
    "samples",
    "safe_fraction",
    "good_fraction",
    "worst_clearance",
    "cvar_clearance",
    "mean_effort",
    "mean_track_sep",
    "robust_safe",
    "robust_good",
    "score",
)
#: Statuses of a run measured to its end (its clearance and effort mean something).
MEASURED = ("good", "collided", "stalled")


@dataclass(frozen=True)
class RobustSettings:
    """How samples are judged (the module docstring).

    Attributes:
        alpha: Largest fraction of a pair's samples that may be unsafe, in [0, 1).
        margin: Clearance a safe sample and a good nominal run need [m], ≥ 0.
        cvar_level: Fraction of the samples the CVaR averages, in (0, 1].
        effort: The effort column of the score.
        safety: Which collision check a sample must pass (``ee``, ``arm``, ``mesh``).
    """

    alpha: float = 0.0
    margin: float = 0.0
    cvar_level: float = 0.1
    effort: str = "ctrl_effort"
    safety: str = "ee"

    def __post_init__(self) -> None:
        alpha = self.alpha
        if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not 0 <= alpha < 1:
            raise ConfigError(
                f"{{alpha}} must be a fraction in [0, 1), got {alpha!r}", field="alpha", value=alpha
            )
        level = self.cvar_level
        if isinstance(level, bool) or not isinstance(level, int | float) or not 0 < level <= 1:
            raise ConfigError(f"cvar_level must be in (0, 1], got {level!r}", field="cvar_level")
        check_margin(self.margin)
        check_effort(self.effort)
        check_safety(self.safety)


class SampleStore(Protocol):
    """What the robust score needs of a results database (``Store`` provides it)."""

    def query(self, name: str, params: Mapping[str, Any] | None = None) -> pd.DataFrame: ...


def sample_safe(runs: pd.DataFrame, settings: RobustSettings) -> pd.Series:
    """Which runs are safe samples (the module docstring); aligned with ``runs.index``."""
    measured = runs["status"].isin(MEASURED)
    safe = measured & (runs["status"] != "collided")
    if settings.safety != "ee":
        safe &= safe_mask(runs.assign(status=runs["status"].where(measured, "diverged")),
                          settings.safety)  # fmt: skip
    if settings.margin > 0.0:
        safe &= (clearance(runs, settings.safety) >= settings.margin).fillna(False).astype(bool)
    return safe.astype(bool)


def _cvar(values: np.ndarray, level: float) -> float:
    """Mean of the ⌈level · n⌉ least of ``values`` (NaN when empty)."""
    if values.size == 0:
        return math.nan
    k = max(1, math.ceil(level * values.size - 1e-12))
    return float(np.sort(values)[:k].mean())


def _mean(values: np.ndarray) -> float:
    """Mean of the finite ``values`` (NaN when there is none)."""
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else math.nan


def _pair_rows(samples: pd.DataFrame, settings: RobustSettings) -> pd.DataFrame:
    """One row per (nominal scenario, r_o, κ1, κ2) of the sample runs: counts and summaries."""
    samples = samples.assign(
        _safe=sample_safe(samples, settings),
        _clearance=clearance(samples, settings.safety),
        _measured=samples["status"].isin(MEASURED),
    )
    samples["_good"] = samples["_safe"] & good_mask(samples)
    rows = []
    keys = ["nominal_hash", "r_o", "k1", "k2"]
    for group, part in samples.groupby(keys, sort=True):
        key: tuple[Any, ...] = tuple(group)
        nominal, r_o, k1, k2 = str(key[0]), float(key[1]), float(key[2]), float(key[3])
        measured = part[part["_measured"]]
        cleared = measured["_clearance"].to_numpy(float)
        cleared = cleared[np.isfinite(cleared)]
        n = len(part)
        efforts = measured[settings.effort].to_numpy(float)
        seps = measured["track_sep"].to_numpy(float)
        rows.append(
            {
                "scenario_hash": nominal,
                "r_o": r_o,
                "k1": k1,
                "k2": k2,
                "samples": n,
                "safe_fraction": float(part["_safe"].sum()) / n,
                "good_fraction": float(part["_good"].sum()) / n,
                "worst_clearance": float(cleared.min()) if cleared.size else math.nan,
                "cvar_clearance": _cvar(cleared, settings.cvar_level),
                "mean_effort": _mean(efforts),
                "mean_track_sep": _mean(seps),
            }
        )
    return pd.DataFrame(rows)


def _nominal_good(
    store: SampleStore,
    hashes: list[str],
    settings: RobustSettings,
    run_ids: Collection[str] | None = None,
) -> pd.DataFrame:
    """Per (scenario, r_o, κ1, κ2) of the nominal scenarios: its run id and whether it is
    good under ``settings`` (a good run, safe, and with clearance ≥ margin); of the runs
    ``run_ids`` only, when given."""
    parts = []
    for key in hashes:
        runs = judged_runs(store, scenario_hash=key)
        if run_ids is not None:
            runs = runs[runs["run_id"].isin(set(run_ids))].reset_index(drop=True)
        if runs.empty:
            continue
        good = good_mask(runs)
        if settings.safety != "ee":
            good &= safe_mask(runs, settings.safety)
        if settings.margin > 0.0:
            good &= (clearance(runs, settings.safety) >= settings.margin).fillna(False)
        parts.append(
            runs[["scenario_hash", "r_o", "k1", "k2", "run_id"]].assign(
                nominal_good=good.astype(bool)
            )
        )
    if not parts:
        return pd.DataFrame(columns=["scenario_hash", "r_o", "k1", "k2", "run_id", "nominal_good"])
    frame = pd.concat(parts, ignore_index=True)
    # the same gains run with two solvers: the good one if any (the ranking's order after)
    frame = frame.sort_values(["nominal_good", "run_id"], ascending=[False, True])
    return frame.drop_duplicates(["scenario_hash", "r_o", "k1", "k2"]).reset_index(drop=True)


def robust_table(store: SampleStore, settings: RobustSettings = RobustSettings()) -> pd.DataFrame:
    """Every sampled gain pair's robust summary and score (:data:`ROBUST_COLUMNS`).

    Raises:
        StoreError: The database holds no sample runs (no ``cbfsweep run --samples``).
        ConfigError: ``safety`` needs a metric that some runs lack.
    """
    samples = store.query("sample_runs", {"nominal_hash": None})
    if samples.empty:
        raise StoreError(
            "the database has no runs of sampled plants; sweep them first ({samples} N)",
            inputs=("samples",),
        )
    pairs = _pair_rows(samples, settings)
    nominal = _nominal_good(store, sorted(pairs["scenario_hash"].unique()), settings)
    return _judged_pairs(pairs, nominal, settings)


def robust_pairs(
    store: SampleStore,
    nominal_hash: str,
    sample_run_ids: Collection[str],
    nominal_run_ids: Collection[str],
    settings: RobustSettings = RobustSettings(),
) -> pd.DataFrame:
    """The robust table (:data:`ROBUST_COLUMNS`) of some pairs of one nominal scenario only.

    The pairs are those of the sample runs ``sample_run_ids`` of scenario ``nominal_hash``,
    judged with their nominal runs among ``nominal_run_ids``, and scored among themselves (a
    search's own pairs: ``cbfsweep search --robust``); with every sample run and nominal run
    of the scenario, it is :func:`robust_table`'s rows of that scenario. No rows when none of
    ``sample_run_ids`` is stored.
    """
    samples = store.query("sample_runs", {"nominal_hash": nominal_hash})
    samples = samples[samples["run_id"].isin(set(sample_run_ids))]
    if samples.empty:
        return pd.DataFrame(columns=list(ROBUST_COLUMNS))
    pairs = _pair_rows(samples.reset_index(drop=True), settings)
    nominal = _nominal_good(store, [nominal_hash], settings, nominal_run_ids)
    return _judged_pairs(pairs, nominal, settings)


def _judged_pairs(
    pairs: pd.DataFrame, nominal: pd.DataFrame, settings: RobustSettings
) -> pd.DataFrame:
    """``pairs`` (:func:`_pair_rows`) judged robust-safe and robust-good with their nominal
    runs (:func:`_nominal_good`), and scored among the robust-good pairs of each radius."""
    keys = ["scenario_hash", "r_o", "k1", "k2"]
    pairs = pairs.merge(nominal, on=keys, how="left").rename(columns={"run_id": "nominal_run_id"})
    full = pairs.groupby(["scenario_hash", "r_o"])["samples"].transform("max")
    unsafe = 1.0 - pairs["safe_fraction"]
    pairs["robust_safe"] = (pairs["samples"] == full) & (unsafe <= settings.alpha + 1e-12)
    pairs["robust_good"] = pairs["robust_safe"] & pairs["nominal_good"].fillna(False).astype(bool)
    pairs["score"] = 0.0
    for _, idx in pairs.groupby(["scenario_hash", "r_o"]).groups.items():
        part = pairs.loc[idx]
        pairs.loc[idx, "score"] = normalised_scores(
            part["mean_effort"].to_numpy(float),
            part["mean_track_sep"].to_numpy(float),
            part["robust_good"].to_numpy(bool),
        )
    short = int((pairs["samples"] < full).sum())
    if short:
        logger.warning(
            "%d gain pairs have fewer samples than their radius's others: not robust-safe "
            "(run the sampled sweep again to finish it)",
            short,
        )
    return pairs.loc[:, list(ROBUST_COLUMNS)].reset_index(drop=True)


@dataclass(frozen=True)
class RobustSummary:
    """What ``cbfsweep score --robust`` did.

    Attributes:
        pairs: Gain pairs scored.
        robust_safe: Pairs that are robust-safe.
        robust_good: Pairs that are robust-good (a positive score).
        samples: The most samples of a pair.
        settings: How the samples were judged.
        scored_at: UTC time stamp of every row (ISO 8601).
    """

    pairs: int
    robust_safe: int
    robust_good: int
    samples: int
    settings: RobustSettings
    scored_at: str


class RobustWritableStore(SampleStore, Protocol):
    def replace_robust_scores(self, rows: Any) -> int: ...


def write_robust_scores(
    store: RobustWritableStore, settings: RobustSettings = RobustSettings()
) -> tuple[RobustSummary, pd.DataFrame]:
    """Replace ``robust_scores`` by :func:`robust_table`'s rows; the summary and the table."""
    table = robust_table(store, settings)
    scored_at = datetime.now(UTC).isoformat(timespec="seconds")
    extra = {
        "alpha": float(settings.alpha),
        "margin": float(settings.margin),
        "cvar_level": float(settings.cvar_level),
        "effort": settings.effort,
        "safety": settings.safety,
        "scored_at": scored_at,
    }
    rows = [
        {**{k: _sql_value(v) for k, v in row.items()}, **extra}
        for row in table.to_dict(orient="records")
    ]
    store.replace_robust_scores(rows)
    summary = RobustSummary(
        len(table),
        int(table["robust_safe"].sum()),
        int(table["robust_good"].sum()),
        int(table["samples"].max()),
        settings,
        scored_at,
    )
    return summary, table


def _sql_value(value: Any) -> Any:
    """A value SQLite binds: flags as 0/1, numpy scalars as Python ones, NA as NULL (SQLite
    binds a NaN as NULL itself)."""
    if isinstance(value, bool | np.bool_):
        return int(value)
    if isinstance(value, np.generic):
        return value.item()
    return None if value is pd.NA else value


def stored_robust_scores(store: SampleStore, scenario_hash: str | None = None) -> pd.DataFrame:
    """The stored robust scores (of one nominal scenario), with their ``rank`` among the
    robust-good pairs of each (scenario, r_o) (NaN: not ranked), best first."""
    frame = store.query("robust_scores", {"scenario_hash": scenario_hash})
    for column in ("robust_safe", "robust_good"):
        frame[column] = frame[column].fillna(0).astype(bool)
    return frame


def best_pairs(table: pd.DataFrame, nominal_best: pd.DataFrame) -> pd.DataFrame:
    """Per (scenario, r_o): the robust-best pair's summary and the nominal-best pair's.

    Args:
        table: The robust table (:func:`~cbfsweep.results.robust.robust_table`).
        nominal_best: The rank-1 nominal runs (``scenario_hash``, ``r_o``, ``k1``, ``k2``).

    Returns:
        One row per (scenario_hash, r_o) with ``robust_*`` and ``nominal_*`` columns (κ1, κ2,
        score, safe fraction, worst and CVaR clearance, mean effort); NaN where there is none.
    """
    keys = ["scenario_hash", "r_o"]
    shown = ["k1", "k2", "score", "safe_fraction", "worst_clearance", "cvar_clearance",
             "mean_effort"]  # fmt: skip
    good = table[table["robust_good"] & (table["score"] > 0)]
    robust = good.sort_values(["score", "k1", "k2"], ascending=[False, True, True])
    robust = robust.groupby(keys, sort=True).head(1)[[*keys, *shown]]
    robust = robust.rename(columns={c: f"robust_{c}" for c in shown})
    nominal = nominal_best[[*keys, "k1", "k2"]].merge(
        table.drop(columns=["score"]), on=[*keys, "k1", "k2"], how="left"
    )
    nominal = nominal.rename(columns={c: f"nominal_{c}" for c in shown if c != "score"})
    radii = table[keys].drop_duplicates()
    out = radii.merge(robust, on=keys, how="left").merge(
        nominal[[*keys, *(f"nominal_{c}" for c in shown if c != "score")]], on=keys, how="left"
    )
    return out.sort_values(keys).reset_index(drop=True)


__all__ = [
    "MEASURED",
    "ROBUST_COLUMNS",
    "RobustSettings",
    "RobustSummary",
    "best_pairs",
    "robust_pairs",
    "robust_table",
    "sample_safe",
    "stored_robust_scores",
    "write_robust_scores",
]
