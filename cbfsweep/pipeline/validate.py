"""Closing the loop: simulate a gain model's predictions at held-out radii and judge them.

For every radius r_o the model proposes (κ1, κ2); around it a 3 × 3 multiplicative
neighbourhood {κ1/f, κ1, κ1·f} × {κ2/f, κ2, κ2·f} (clipped to the grid's gain range) is
simulated too. The prediction's *relative score* is its normalised score within that local set
(:func:`cbfsweep.results.score.normalised_scores`, minima over the local good runs) divided by the
best
score of the set: 1 means no neighbour beats it, 0 means it is not a good run.

Every simulation goes through the sweep engine (:func:`cbfsweep.pipeline.sweep.plan_runs`,
:func:`cbfsweep.pipeline.sweep.execute`) into the results database, under a sweep named
``validate:<model kind>`` (:data:`cbfsweep.results.score.HELD_OUT_SWEEP_PREFIX`): a rerun simulates
nothing, and these held-out runs never enter a training table. :func:`validate_in_database`
is what the ``validate`` command calls; training (``train``, its cross-validations through
these functions) is :mod:`cbfsweep.pipeline.train`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..core.config import RunSpec, Scenario, load_scenario, scenario_hash
from ..core.simulate import Metrics
from ..exceptions import CbfsweepError, ConfigError, ModelError
from ..results.score import (
    HELD_OUT_SWEEP_PREFIX,
    RADIUS_TOLERANCE,
    check_effort,
    judged_runs,
    normalised_scores,
)
from ..results.store import METRIC_COLUMNS, Store
from .dataset import (
    resolve_scenario_hash,
)
from .grids import LOCAL_FACTOR
from .scenario_features import scenario_feature_values
from .surrogate import (
    PAPER_GAIN_RANGE,
    GainModel,
    GainPrediction,
    feature_table,
    fit_model,
    table_features,
)
from .sweep import Execution, NewSweep, execute, plan_runs

logger = logging.getLogger(__name__)


def local_grid(
    k1: float, k2: float, factor: float = LOCAL_FACTOR, gain_range: tuple[float, float] = (0, 1e9)
) -> tuple[tuple[float, float], ...]:
    """The prediction first, then its multiplicative neighbours, clipped and without repeats.

    Args:
        k1: Predicted κ1 [1/s²].
        k2: Predicted κ2 [1/s].
        factor: Ratio between neighbours, > 1.
        gain_range: (κ_min, κ_max) every gain is clipped to.

    Returns:
        Up to 9 distinct (κ1, κ2) pairs; element 0 is (k1, k2).
    """
    if not (math.isfinite(factor) and factor > 1.0):
        raise ConfigError(f"the local grid factor must be > 1, got {factor!r}")
    lo, hi = gain_range
    pairs: list[tuple[float, float]] = [(k1, k2)]
    for m1 in (1.0 / factor, 1.0, factor):
        for m2 in (1.0 / factor, 1.0, factor):
            pair = (float(np.clip(k1 * m1, lo, hi)), float(np.clip(k2 * m2, lo, hi)))
            if pair not in pairs:
                pairs.append(pair)
    return tuple(pairs)


def scored_effort(store: Store) -> str:
    """The effort the database's scores were computed with (ctrl_effort if unscored)."""
    settings = store.query("score_settings", {})
    return str(settings["effort"].iloc[0]) if len(settings) else "ctrl_effort"


def held_out_sweep(model_kind: str) -> str:
    """The name of the sweep that holds the runs validating a model of ``model_kind``."""
    return f"{HELD_OUT_SWEEP_PREFIX}{model_kind}"


def metrics_of(row: dict[str, Any]) -> Metrics:
    """The :class:`Metrics` of a stored ``runs`` row (of a run that did not fail)."""
    return Metrics(**{name: row[name] for name in METRIC_COLUMNS})


def simulate_held_out(
    store: Store,
    scenario: Scenario,
    specs: Sequence[RunSpec],
    *,
    sweep: str,
    solver: str = "auto",
    jobs: int = 2,
) -> list[Metrics]:
    """Metrics of every run, in the order of ``specs``, through the sweep engine.

    The runs the database lacks are simulated (``jobs`` loky workers, clamped to the cores)
    and stored under the held-out sweep named ``sweep``; stored ones are reused.

    Raises:
        ConfigError: An unknown solver, or a radius whose obstacle contains the start pose.
        CbfsweepError: A run raised (stored as ``failed``); names the run and the error.
    """
    plan = plan_runs(scenario, specs, solver, execution=Execution(jobs))
    result = execute(store, plan, sweep=NewSweep(sweep, reuse_finished=True))
    for row in result.rows:
        if row["status"] == "failed":
            raise CbfsweepError(
                f"run r_o={row['r_o']:g} k1={row['k1']:g} k2={row['k2']:g} failed: {row['error']}"
            )
    return [metrics_of(row) for row in result.rows]


@dataclass(frozen=True)
class RadiusValidation:
    """The verdict on one held-out radius.

    Attributes:
        prediction: What the model proposed (after clipping).
        metrics: Metrics of the run with the predicted gains.
        held_out: r_o was not one of the training radii.
        local_gains: The (κ1, κ2) of the local grid; element 0 is the prediction.
        local_good: Which local runs were good.
        local_scores: Normalised scores within the local set.
        relative_score: local_scores[0] / max(local_scores); 0 when the prediction is not
            good, NaN when no local run is good.
        best_k1: κ1 of the best local run (NaN when none is good).
        best_k2: κ2 of the best local run.
    """

    prediction: GainPrediction
    metrics: Metrics
    held_out: bool
    local_gains: tuple[tuple[float, float], ...]
    local_good: tuple[bool, ...]
    local_scores: tuple[float, ...]
    relative_score: float
    best_k1: float
    best_k2: float

    @property
    def good_run(self) -> bool:
        """The predicted gains gave a good run."""
        return self.metrics.good_run

    def as_dict(self) -> dict[str, object]:
        """Plain JSON-able dict: r_o, k1, k2, outcome, good_run, relative score, local best."""
        return {
            **self.prediction.as_dict(),
            "held_out": self.held_out,
            "outcome": self.metrics.outcome,
            "good_run": self.good_run,
            "relative_score": self.relative_score,
            "local_score": self.local_scores[0],
            "local_good": int(sum(self.local_good)),
            "local_runs": len(self.local_gains),
            "best_k1": self.best_k1,
            "best_k2": self.best_k2,
            "metrics": self.metrics.as_dict(),
        }


def validate_model(
    model: GainModel,
    radii: Sequence[float],
    scenario: Scenario,
    *,
    store: Store,
    solver: str = "auto",
    jobs: int = 2,
    factor: float = LOCAL_FACTOR,
    effort: str = "ctrl_effort",
) -> list[RadiusValidation]:
    """Simulate the model's gains and their local grid at every radius.

    Args:
        model: The gain model.
        radii: Obstacle radii [m], ideally not among the training radii.
        scenario: The scenario the model was trained on.
        store: The results database the runs are stored in (and reused from).
        solver: QP path of the simulations.
        jobs: joblib (loky) workers.
        factor: Ratio between neighbours of the local grid.
        effort: Effort column of the local score (the one the training table was scored with).

    Raises:
        ConfigError: A radius ≤ 0, a factor ≤ 1, or an unknown effort.
        ModelError: The model predicts NaN.
    """
    check_effort(effort)
    trained = model.metadata.r_o_values
    features = model.features_of(scenario, "the scenario")
    predictions = [model.predict(float(r_o), features) for r_o in radii]
    grids = [local_grid(p.k1, p.k2, factor, model.metadata.gain_range) for p in predictions]
    specs = [
        RunSpec(p.r_o, k1, k2)
        for p, grid in zip(predictions, grids, strict=True)
        for k1, k2 in grid
    ]
    logger.info("validating %d radii with %d simulations", len(radii), len(specs))
    metrics = simulate_held_out(
        store, scenario, specs, sweep=held_out_sweep(model.kind), solver=solver, jobs=jobs
    )
    out = []
    start = 0
    for prediction, grid in zip(predictions, grids, strict=True):
        local = metrics[start : start + len(grid)]
        start += len(grid)
        good = np.array([m.good_run for m in local], dtype=bool)
        scores = normalised_scores(
            np.array([getattr(m, effort) for m in local], dtype=float),
            np.array([m.track_sep for m in local], dtype=float),
            good,
        )
        best = int(np.argmax(scores)) if good.any() else -1
        relative = float(scores[0] / scores[best]) if best >= 0 else math.nan
        held_out = not any(abs(prediction.r_o - r) <= RADIUS_TOLERANCE for r in trained)
        if not held_out:
            logger.warning("r_o = %g m is one of the training radii, not held out", prediction.r_o)
        out.append(
            RadiusValidation(
                prediction=prediction,
                metrics=local[0],
                held_out=held_out,
                local_gains=grid,
                local_good=tuple(bool(g) for g in good),
                local_scores=tuple(float(s) for s in scores),
                relative_score=relative,
                best_k1=grid[best][0] if best >= 0 else math.nan,
                best_k2=grid[best][1] if best >= 0 else math.nan,
            )
        )
    return out


def simulated_cv(
    folds: pd.DataFrame,
    runs: pd.DataFrame,
    scenario: Scenario,
    *,
    store: Store,
    sweep: str,
    gain_range: tuple[float, float],
    solver: str = "auto",
    jobs: int = 2,
    effort: str = "ctrl_effort",
) -> pd.DataFrame:
    """Close the loop on leave-one-radius-out CV: simulate each fold's prediction.

    Args:
        folds: Output of :func:`cbfsweep.pipeline.cross_validation.leave_one_radius_out`
            (r_o, k1, k2, ...).
        runs: The swept runs of the same scenario (columns r_o, good_run, track_sep and
            ``effort``), e.g. :func:`cbfsweep.results.score.scoring_inputs` of one scenario.
        scenario: The scenario of those runs.
        store: The results database the runs are stored in (and reused from).
        sweep: Name of the held-out sweep they are stored under.
        gain_range: Predictions are clipped to it before simulating.
        solver: QP path.
        jobs: joblib workers.
        effort: Effort column of the score.

    Returns:
        One row per fold: ``r_o, k1, k2`` (clipped), ``outcome``, ``good_run``,
        ``min_clearance`` and ``score_vs_grid``: the run's score among the swept runs of its
        radius plus itself (minima over all of their good runs) divided by the best score
        there — 1 means it beats every swept gain pair, 0 that it is not a good run.
    """
    check_effort(effort)
    lo, hi = gain_range
    gains = np.clip(folds[["k1", "k2"]].to_numpy(float), lo, hi)
    specs = [
        RunSpec(float(r_o), float(k1), float(k2))
        for r_o, (k1, k2) in zip(folds["r_o"].to_numpy(float), gains, strict=True)
    ]
    metrics = simulate_held_out(store, scenario, specs, sweep=sweep, solver=solver, jobs=jobs)
    rows = []
    for spec, m in zip(specs, metrics, strict=True):
        group = runs[
            np.isclose(runs["r_o"].to_numpy(float), spec.r_o, rtol=0, atol=RADIUS_TOLERANCE)
        ]
        scores = normalised_scores(
            np.append(group[effort].to_numpy(float), getattr(m, effort)),
            np.append(group["track_sep"].to_numpy(float), m.track_sep),
            np.append(group["good_run"].to_numpy(bool), m.good_run),
        )
        best = float(scores.max())
        rows.append(
            {
                "r_o": spec.r_o,
                "k1": spec.k1,
                "k2": spec.k2,
                "outcome": m.outcome,
                "good_run": m.good_run,
                "min_clearance": m.min_clearance,
                "score_vs_grid": float(scores[-1] / best) if best > 0 else math.nan,
            }
        )
    return pd.DataFrame(rows)


def leave_one_scenario_out(
    table: pd.DataFrame,
    store: Store,
    kind: str = "mlp",
    *,
    seed: int = 0,
    target_space: str = "linear",
    gain_range: tuple[float, float] = PAPER_GAIN_RANGE,
    solver: str = "auto",
    jobs: int = 2,
    effort: str = "ctrl_effort",
    sweep: str | None = None,
    top_ranks: int | None = None,
) -> pd.DataFrame:
    """Leave-one-scenario-out on a family table, every held-out prediction simulated.

    For each scenario point of the table (its ``scenario_hash``, all its r_o rows), fit a
    model of ``kind`` on the other points, predict the point's gains at each of its radii from
    its stored scenario's features (clipped to ``gain_range``), simulate them in that scenario
    through the sweep engine (stored under the held-out sweep ``sweep``, by default
    ``validate:<kind>:loso``; a rerun simulates nothing), and score the run together with the
    point's grid runs of that radius (:func:`normalised_scores`, minima over their good runs).

    Args:
        table: A family training table: r_o, feature columns, ``scenario_hash``, k1, k2,
            score, rank (:func:`cbfsweep.pipeline.surrogate.feature_table`).
        store: The database of the family's grid runs (opened for writing).
        kind, seed, target_space, top_ranks: The model fitted in each fold (:func:`fit_model`).
        gain_range: Predictions are clipped to it before simulating.
        solver: QP path.
        jobs: joblib workers.
        effort: Effort column of the score.
        sweep: Name of the held-out sweep.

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
    check_effort(effort)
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
    sweep = sweep or f"{held_out_sweep(kind)}:loso"
    names = features[1:]
    lo, hi = gain_range
    rows = []
    for number, key in enumerate(points, start=1):
        held = table[table["scenario_hash"] == key]
        scenario = store.scenario(key)
        values = scenario_feature_values(scenario, names)
        for name, value in values.items():
            listed = held[name].to_numpy(float)
            if not np.allclose(listed, value, rtol=1e-9, atol=1e-12):
                raise ConfigError(
                    f"scenario {key}: the table gives {name} = {listed[0]:g}, its stored "
                    f"scenario {value:g}"
                )
        model = fit_model(
            table[table["scenario_hash"] != key],
            kind,
            seed,
            target_space,
            gain_range,
            features=features,
            top_ranks=top_ranks,
        )
        radii = sorted(set(held["r_o"].to_numpy(float)))
        X = np.array([[r_o, *values.values()] for r_o in radii])
        gains = np.clip(model.predict_raw(X)[0], lo, hi)
        if np.isnan(gains).any():
            raise ModelError(f"the {kind} model predicts NaN gains at scenario {key}")
        specs = [
            RunSpec(float(r_o), float(k1), float(k2))
            for r_o, (k1, k2) in zip(radii, gains, strict=True)
        ]
        logger.info(
            "leave-one-scenario-out: point %d/%d (%s), %d run(s)",
            number,
            len(points),
            key,
            len(specs),
        )
        metrics = simulate_held_out(store, scenario, specs, sweep=sweep, solver=solver, jobs=jobs)
        grid = judged_runs(store, scenario_hash=key, grid_only=True)
        for spec, m in zip(specs, metrics, strict=True):
            rows.append({"scenario_hash": key, **values, **_scored_against(spec, m, grid, effort)})
    return pd.DataFrame(rows)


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


@dataclass(frozen=True)
class Validation:
    """What ``cbfsweep validate`` reports: the verdict on every radius of one model.

    Attributes:
        model_kind: ``mlp``, ``gp`` or ``interp``.
        scenario_hash: The scenario the runs ran in.
        effort: The effort column of the local scores.
        factor: Ratio between neighbours of the local grid.
        radii: One verdict per radius, in the order given.
    """

    model_kind: str
    scenario_hash: str
    effort: str
    factor: float
    radii: list[RadiusValidation]

    @property
    def failures(self) -> list[RadiusValidation]:
        """The radii whose predicted gains are not a good run."""
        return [r for r in self.radii if not r.good_run]

    def as_dict(self) -> dict[str, Any]:
        """The JSON object of ``validate --json``."""
        return {
            "model": self.model_kind,
            "scenario_hash": self.scenario_hash,
            "effort": self.effort,
            "factor": self.factor,
            "all_good": not self.failures,
            "radii": [r.as_dict() for r in self.radii],
        }


def validation_scenario(
    store: Store,
    model: GainModel,
    scenario_hash_option: str | None = None,
    scenario_file: Path | None = None,
) -> Scenario:
    """The scenario to validate ``model`` in: its own, or the one chosen in the database.

    A family model (scenario features besides r_o) validated with ``scenario_file`` alone runs
    in that file's scenario even when the database holds no run of it: a point of the family
    off its grid.

    Raises:
        ConfigError: The chosen scenario differs from the model's (beyond its learned
            features), or none can be chosen.
    """
    if (
        scenario_file is not None
        and scenario_hash_option is None
        and model.metadata.scenario_features
    ):
        return model.scenario_for(
            load_scenario(scenario_file), f"{{scenario_file}} {scenario_file}"
        )
    given: Scenario | None = None
    if (
        scenario_hash_option is not None
        or scenario_file is not None
        or model.metadata.trained_scenario is None
    ):
        given = store.scenario(resolve_scenario_hash(store, scenario_hash_option, scenario_file))
    return model.scenario_for(given, "{scenario_hash}/{scenario_file}")


def validate_in_database(
    db: Path,
    model: GainModel,
    radii: Sequence[float],
    *,
    scenario_hash_option: str | None = None,
    scenario_file: Path | None = None,
    solver: str = "auto",
    jobs: int = 2,
    factor: float = LOCAL_FACTOR,
) -> Validation:
    """Validate ``model`` at ``radii`` with the effort ``db`` was scored with; store the runs.

    ``db`` is opened for writing (its writer lock is held while the runs are simulated).
    """
    with Store.open(db) as store:
        effort = scored_effort(store)
        scenario = validation_scenario(store, model, scenario_hash_option, scenario_file)
        results = validate_model(
            model,
            radii,
            scenario,
            store=store,
            solver=solver,
            jobs=jobs,
            factor=factor,
            effort=effort,
        )
    return Validation(model.kind, scenario_hash(scenario), effort, factor, results)


__all__ = [
    "LOCAL_FACTOR",
    "RadiusValidation",
    "Validation",
    "held_out_sweep",
    "leave_one_scenario_out",
    "local_grid",
    "loso_summary",
    "metrics_of",
    "scored_effort",
    "simulate_held_out",
    "simulated_cv",
    "validate_in_database",
    "validate_model",
    "validation_scenario",
]
