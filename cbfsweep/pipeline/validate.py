"""Held-out validation: simulate a gain model's predictions at held-out radii and judge them.

For every radius r_o the model proposes (κ1, κ2); around it a 3 × 3 multiplicative
neighbourhood {κ1/f, κ1, κ1·f} × {κ2/f, κ2, κ2·f} (clipped to the grid's gain range) is
simulated too. The prediction's *relative score* is its normalised score within that local set
(:func:`cbfsweep.results.score.normalised_scores`, minima over the local good runs) divided by
the best score of the set: 1 means no neighbour beats it, 0 means it is not a good run.

Every simulation is a held-out run (:mod:`cbfsweep.pipeline.held_out`: through the sweep
engine into the results database, under ``validate:<model kind>``; a rerun simulates nothing).
:func:`validate_in_database` is what the ``validate`` command calls; :func:`simulated_cv` closes
the loop on ``train``'s leave-one-radius-out. Training is :mod:`cbfsweep.pipeline.train`,
leave-one-scenario-out :mod:`cbfsweep.pipeline.loso`; their names and the held-out runs' are
importable from here too.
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
from ..exceptions import ConfigError
from ..results.score import RADIUS_TOLERANCE, check_effort, normalised_scores
from ..results.store import Store
from .dataset import resolve_scenario_hash
from .grids import LOCAL_FACTOR
from .held_out import HeldOut, held_out_sweep, metrics_of, scored_effort, simulate_held_out
from .loso import leave_one_scenario_out, loso_summary
from .surrogate import GainModel, GainPrediction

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
    held_out: HeldOut,
) -> pd.DataFrame:
    """Close the loop on leave-one-radius-out CV: simulate each fold's prediction.

    Args:
        folds: Output of :func:`cbfsweep.pipeline.cross_validation.leave_one_radius_out`
            (r_o, k1, k2, ...).
        runs: The swept runs of the same scenario (columns r_o, good_run, track_sep and
            the effort), e.g. :func:`cbfsweep.results.score.scoring_inputs` of one scenario.
        scenario: The scenario of those runs.
        store: The results database the runs are stored in (and reused from).
        sweep: Name of the held-out sweep they are stored under.
        held_out: Clipping range (predictions are clipped to it before they run), solver,
            jobs and effort of the score.

    Returns:
        One row per fold: ``r_o, k1, k2`` (clipped), ``outcome``, ``good_run``,
        ``min_clearance`` and ``score_vs_grid``: the run's score among the swept runs of its
        radius plus itself (minima over all of their good runs) divided by the best score
        there — 1 means it beats every swept gain pair, 0 that it is not a good run.
    """
    effort = held_out.effort
    gains = held_out.clip(folds[["k1", "k2"]].to_numpy(float))
    specs = [
        RunSpec(float(r_o), float(k1), float(k2))
        for r_o, (k1, k2) in zip(folds["r_o"].to_numpy(float), gains, strict=True)
    ]
    metrics = simulate_held_out(
        store, scenario, specs, sweep=sweep, solver=held_out.solver, jobs=held_out.jobs
    )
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
    "HeldOut",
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
