"""What every search strategy works with: the gains, their box, the runs and the history.

Kept apart from :mod:`cbfsweep.search` (the package re-exports all of it) so that the
strategies (:mod:`~cbfsweep.search.greedy`, :mod:`~cbfsweep.search.random_search`,
:mod:`~cbfsweep.search.optuna_search`) import it without importing the package that builds them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from ..exceptions import ConfigError
from ..results.score import best_first, check_effort, normalised_scores


def _check_gain(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    if value <= 0:
        raise ConfigError(f"{name} must be positive, got {value!r}")
    return float(value)


def round_gain(value: float, digits: int = 4) -> float:
    """``value`` rounded to ``digits`` significant digits, so equal gains give equal run ids."""
    if value == 0 or not math.isfinite(value):
        return value
    return float(f"{value:.{digits}g}")


@dataclass(frozen=True)
class Gains:
    """One proposal: κ1 (on h) [1/s²] and κ2 (on ḣ) [1/s], both positive and finite."""

    k1: float
    k2: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "k1", _check_gain("k1", self.k1))
        object.__setattr__(self, "k2", _check_gain("k2", self.k2))


@dataclass(frozen=True)
class SearchSpace:
    """The box every strategy searches: κ1, κ2 ∈ [k_min, k_max] (log scale for the samplers).

    The default is the range of the paper grid, 1 … 100.
    """

    k_min: float = 1.0
    k_max: float = 100.0

    def __post_init__(self) -> None:
        _check_gain("k_min", self.k_min)
        _check_gain("k_max", self.k_max)
        if self.k_max <= self.k_min:
            raise ConfigError(f"k_max ({self.k_max}) must exceed k_min ({self.k_min})")


@dataclass(frozen=True)
class RunRow:
    """What an evaluator knows of one run (the inputs of
    :func:`cbfsweep.results.score.scoring_inputs`).

    Attributes:
        run_id: Content-derived id of the run.
        k1, k2: Gains that were run (the grid point in oracle mode).
        status: ``good``, ``collided``, ``stalled``, ``diverged`` or ``failed``.
        good_run: The run is good (status ``good`` and the metric says so).
        ctrl_effort: Σ|τ|·dt [N·m·s] (NaN for a failed run).
        ctrl_effort_dyn: Σ|τ − G|·dt [N·m·s].
        track_sep: Σ|p_ee − p_d|·dt [m·s].
        fresh: Simulated by this evaluation (False: reused from the database or the oracle).
    """

    run_id: str
    k1: float
    k2: float
    status: str
    good_run: bool
    ctrl_effort: float
    ctrl_effort_dyn: float
    track_sep: float
    fresh: bool = False


class Evaluator(Protocol):
    """Turns proposals into runs of one scenario and solver."""

    def evaluate(self, r_o: float, gains: Sequence[Gains]) -> list[RunRow]:
        """One row per proposal, in order (simulating, reusing or looking up as needed)."""
        ...


@dataclass(frozen=True)
class Step:
    """One answered proposal.

    Attributes:
        proposal: What the strategy asked for.
        run: The run that answered it.
        new: First time this search proposed these gains (it cost one simulation).
        simulations: Simulations spent after this step.
    """

    proposal: Gains
    run: RunRow
    new: bool
    simulations: int


@dataclass
class History:
    """Every step of a search and the current score of each, re-scored after each step.

    ``scores[n]`` is step n's score normalised over the distinct runs of the search so far
    (score = good × (½·E_min/E + ½·T_min/T), minima over the good runs;
    :mod:`cbfsweep.results.score`).
    """

    effort: str = "ctrl_effort"
    steps: list[Step] = field(default_factory=list)
    scores: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    _seen: set[tuple[float, float]] = field(default_factory=set, repr=False)
    # effort, track_sep, good (0/1), k1, k2 of every step; rows beyond len(steps) are unused
    _table: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((64, 5)), repr=False)

    def __post_init__(self) -> None:
        check_effort(self.effort)

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def simulations(self) -> int:
        """Distinct proposals so far: the simulations a real search runs."""
        return self.steps[-1].simulations if self.steps else 0

    @property
    def run_ids(self) -> frozenset[str]:
        """Distinct runs that answered so far (grid points in oracle mode)."""
        return frozenset(s.run.run_id for s in self.steps)

    def append(self, proposal: Gains, run: RunRow) -> Step:
        """Record the answer to ``proposal`` and re-score every step."""
        key = (proposal.k1, proposal.k2)
        new = key not in self._seen
        self._seen.add(key)
        step = Step(proposal, run, new, self.simulations + int(new))
        self.steps.append(step)
        n = len(self.steps)
        if n > len(self._table):
            self._table = np.concatenate([self._table, np.zeros_like(self._table)])
        self._table[n - 1] = (
            getattr(run, self.effort),
            run.track_sep,
            float(run.good_run),
            run.k1,
            run.k2,
        )
        table = self._table[:n]
        # Repeated runs do not change the minima, so scoring every step equals scoring the
        # distinct runs and copying.
        self.scores = normalised_scores(table[:, 0], table[:, 1], table[:, 2] > 0.5)
        return step

    def best_index(self, upto: int | None = None) -> int:
        """Index of the incumbent among the first ``upto`` steps (all by default).

        The best by :func:`cbfsweep.results.score.best_first` (highest score, then the smaller κ1,
        κ2, run id: the ranking of ``cbfsweep dataset``), and then the earlier step (within
        one search equal gains are the same run). Scores are the current ones.
        """
        n = len(self.steps) if upto is None else upto
        if n == 0:
            raise ConfigError("the search has no runs yet")
        table = self._table[:n]
        run_ids = [s.run.run_id for s in self.steps[:n]]
        return int(best_first(self.scores[:n], table[:, 3], table[:, 4], run_ids)[0])
