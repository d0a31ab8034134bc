"""Held-out runs: the simulations that judge a gain model, stored where no table reads them.

Every held-out run goes through the sweep engine (:func:`cbfsweep.pipeline.sweep.plan_runs`,
:func:`cbfsweep.pipeline.sweep.execute`) into the results database, under a sweep named
``validate:<model kind>`` (:data:`cbfsweep.results.score.HELD_OUT_SWEEP_PREFIX`, and a suffix
``:cv`` or ``:loso`` for the cross-validations): a rerun simulates nothing, and these runs never
enter a training table. :class:`HeldOut` holds how they are simulated and scored; held-out
validation (:mod:`cbfsweep.pipeline.validate`), leave-one-scenario-out
(:mod:`cbfsweep.pipeline.loso`) and training (:mod:`cbfsweep.pipeline.train`) share it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..core.config import RunSpec, Scenario
from ..core.simulate import Metrics
from ..exceptions import CbfsweepError, ConfigError
from ..results.score import HELD_OUT_SWEEP_PREFIX, check_effort
from ..results.store import METRIC_COLUMNS, Store
from .surrogate import PAPER_GAIN_RANGE
from .sweep import Execution, NewSweep, execute, plan_runs


@dataclass(frozen=True)
class HeldOut:
    """How held-out runs are simulated and scored.

    Attributes:
        gain_range: (κ_min, κ_max) every predicted gain is clipped to before it runs.
        solver: QP path of the simulations.
        jobs: joblib (loky) workers, ≥ 1 (clamped to the cores).
        effort: Effort column of the score (the one the training table was scored with).

    Raises:
        ConfigError: An unknown effort, ``jobs`` < 1, or a gain range that is no interval.
    """

    gain_range: tuple[float, float] = PAPER_GAIN_RANGE
    solver: str = "auto"
    jobs: int = 2
    effort: str = "ctrl_effort"

    def __post_init__(self) -> None:
        check_effort(self.effort)
        if self.jobs < 1:
            raise ConfigError(f"jobs must be ≥ 1, got {self.jobs}", field="jobs", value=self.jobs)
        lo, hi = self.gain_range
        if not lo <= hi:
            raise ConfigError(f"the gain range ({lo:g}, {hi:g}) is no interval")

    def clip(self, gains: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """``gains`` (shape (n, 2): κ1 [1/s²], κ2 [1/s]) clipped to :attr:`gain_range`."""
        lo, hi = self.gain_range
        return np.clip(np.asarray(gains, dtype=float), lo, hi)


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


__all__ = ["HeldOut", "held_out_sweep", "metrics_of", "scored_effort", "simulate_held_out"]
