"""Closing the loop: simulate a gain model's predictions at held-out radii and judge them.

For every radius r_o the model proposes (κ1, κ2); around it a 3 × 3 multiplicative
neighbourhood {κ1/f, κ1, κ1·f} × {κ2/f, κ2, κ2·f} (clipped to the grid's gain range) is
simulated too. The prediction's *relative score* is its normalised score within that local set
(:func:`cbfsweep.score.normalised_scores`, minima over the local good runs) divided by the best
score of the set: 1 means no neighbour beats it, 0 means it is not a good run.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import joblib
import numpy as np
import pandas as pd

from .config import RunSpec, Scenario
from .exceptions import ConfigError
from .score import check_effort, normalised_scores
from .simulate import Metrics
from .surrogate import GainModel, GainPrediction
from .sweep import worker_simulator

logger = logging.getLogger(__name__)

#: Default ratio between neighbouring gains of the local grid.
LOCAL_FACTOR = 1.5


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


def _run(scenario: Scenario, solver: str, spec: RunSpec) -> Metrics:
    return worker_simulator(scenario, solver).run(spec).metrics


def simulate_specs(
    scenario: Scenario, specs: Sequence[RunSpec], solver: str = "auto", jobs: int = 2
) -> list[Metrics]:
    """Metrics of every run, in the order of ``specs`` (the same for any ``jobs``).

    ``jobs`` above the number of cores is clamped to it (more processes only cost memory).
    """
    cores = os.cpu_count() or 1
    if jobs > cores:
        logger.warning("--jobs %d is more than the %d cores here: using %d", jobs, cores, cores)
        jobs = cores
    if jobs <= 1 or len(specs) <= 1:
        return [_run(scenario, solver, spec) for spec in specs]
    parallel = joblib.Parallel(n_jobs=jobs, backend="loky")
    return list(parallel(joblib.delayed(_run)(scenario, solver, spec) for spec in specs))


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
    predictions = [model.predict(float(r_o)) for r_o in radii]
    grids = [local_grid(p.k1, p.k2, factor, model.metadata.gain_range) for p in predictions]
    specs = [
        RunSpec(p.r_o, k1, k2)
        for p, grid in zip(predictions, grids, strict=True)
        for k1, k2 in grid
    ]
    logger.info("validating %d radii with %d simulations", len(radii), len(specs))
    metrics = simulate_specs(scenario, specs, solver, jobs)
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
        held_out = not any(abs(prediction.r_o - r) <= 1e-9 for r in trained)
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
    gain_range: tuple[float, float],
    solver: str = "auto",
    jobs: int = 2,
    effort: str = "ctrl_effort",
) -> pd.DataFrame:
    """Close the loop on leave-one-radius-out CV: simulate each fold's prediction.

    Args:
        folds: Output of :func:`cbfsweep.surrogate.leave_one_radius_out` (r_o, k1, k2, ...).
        runs: The swept runs of the same scenario (columns r_o, good_run, track_sep and
            ``effort``), e.g. :func:`cbfsweep.score.scoring_inputs` of one scenario.
        scenario: The scenario of those runs.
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
    metrics = simulate_specs(scenario, specs, solver, jobs)
    rows = []
    for spec, m in zip(specs, metrics, strict=True):
        group = runs[np.isclose(runs["r_o"].to_numpy(float), spec.r_o, rtol=0, atol=1e-9)]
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


__all__ = [
    "LOCAL_FACTOR",
    "RadiusValidation",
    "local_grid",
    "simulate_specs",
    "simulated_cv",
    "validate_model",
]
