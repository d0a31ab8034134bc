"""Predict, then refine: a local pattern search on the log-gain lattice around a start.

The start (the model's prediction, or a neighbour's best gains) is simulation 1. From there
:class:`PatternSearch` is a compass search in (ln κ1, ln κ2) with one step per gain:

- steps start at ``ln 2`` for κ1 and ``ln 1.25`` for κ2: the score is flat along κ1 and sharp
  along κ2 (docs/scoring.md: the best runs sit one κ2 step above the collision boundary, while
  κ1 from 10 to 90 scores within a few per cent), so κ2 is probed about three times finer;
- the four neighbours κ·e^{±step} of the incumbent are polled one at a time, in an order chosen
  by the incumbent's outcome — good: κ2 down first (towards the boundary, better tracking), then
  κ2 up, κ1 up, κ1 down; collided, diverged or failed: only κ2 up and κ1 down (more braking);
  stalled: only κ2 down and κ1 up (less braking) — and a direction that just improved is
  polled first again (a pattern move);
- polling is opportunistic: the first neighbour that becomes the incumbent is the new centre;
- when no neighbour improves, both steps halve if the incumbent is a good run (converge) and
  double if it is not (look further for a good run); the search stops when both steps are below
  ``ln 1.02`` (2 %), or when the budget of simulations is spent.

Gains are clipped to the search box and rounded to 4 significant digits (so a repeat reuses
its run); a neighbour already run is skipped without cost.

**Scoring.** A run's score is normalised over a group of runs. Refine scores its candidates
together with the runs it made, and only those: the paper score of ``cbfsweep search``
(score = good × (½·E_min/E + ½·T_min/T), minima over the good runs of this refinement so far,
re-scored after each run; :class:`cbfsweep.search.History`). Its answer is the incumbent by
that score (:meth:`History.best_index`, the ranking of ``cbfsweep dataset``). Because the start
is one of the runs scored, the answer is never worse than the start: its score is at least
the start's on that common scale, and if the start was a good run so is the answer.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..core.config import Scenario
from ..exceptions import ConfigError
from ..results.store import Store
from . import (
    Evaluator,
    Gains,
    History,
    SearchResult,
    SearchSpace,
    Step,
    round_gain,
    run_search,
)

#: First steps in ln κ1 and ln κ2 (factors 2 and 1.25).
INITIAL_STEPS = (math.log(2.0), math.log(1.25))
#: The search has converged once both steps are below this (2 %).
MIN_STEP = math.log(1.02)
#: Largest step (a factor of 10): how far an unsuccessful search looks for a good run.
MAX_STEP = math.log(10.0)

# (d1, d2) unit moves in (ln κ1, ln κ2), in polling order, by the incumbent's outcome.
_UP2, _DOWN2, _UP1, _DOWN1 = (0, 1), (0, -1), (1, 0), (-1, 0)
POLL_ORDER: dict[str, tuple[tuple[int, int], ...]] = {
    "good": (_DOWN2, _UP2, _UP1, _DOWN1),
    "collided": (_UP2, _DOWN1),
    "diverged": (_UP2, _DOWN1),
    "failed": (_UP2, _DOWN1),
    "stalled": (_DOWN2, _UP1),
}


@dataclass
class PatternSearch:
    """The local search of :mod:`cbfsweep.search.refine` behind the ask/tell interface.

    Args:
        start: The first gains (simulation 1), clipped to ``space``.
        space: The box of gains.
        steps: First steps (ln κ1, ln κ2).
    """

    start: Gains
    space: SearchSpace = field(default_factory=SearchSpace)
    steps: tuple[float, float] = INITIAL_STEPS
    name: str = "refine"
    stop_reason: str | None = None
    moves: list[str] = field(default_factory=list)
    _centre: int = -1
    _step: list[float] = field(default_factory=list)
    _queue: list[tuple[int, int]] = field(default_factory=list)
    _last: tuple[int, int] | None = None
    _preferred: tuple[int, int] | None = None
    _seen: set[tuple[float, float]] = field(default_factory=set)
    _history: History | None = None

    def __post_init__(self) -> None:
        for step in self.steps:
            if not (math.isfinite(step) and step > 0):
                raise ConfigError(f"refine steps must be positive, got {self.steps!r}")
        self._step = list(self.steps)
        self.start = Gains(self._clip(self.start.k1), self._clip(self.start.k2))

    def _clip(self, value: float) -> float:
        return min(max(round_gain(value), self.space.k_min), self.space.k_max)

    def _centre_gains(self) -> Gains:
        assert self._history is not None
        run = self._history.steps[self._centre].run
        return Gains(run.k1, run.k2)

    def _candidate(self, move: tuple[int, int]) -> Gains:
        centre = self._centre_gains()
        k1 = self._clip(centre.k1 * math.exp(move[0] * self._step[0]))
        k2 = self._clip(centre.k2 * math.exp(move[1] * self._step[1]))
        return Gains(k1, k2)

    def _poll(self) -> None:
        """Queue the four moves around the centre, the preferred (last successful) first."""
        assert self._history is not None
        run = self._history.steps[self._centre].run
        order = list(POLL_ORDER.get(run.status, POLL_ORDER["collided"]))
        if self._preferred in order:
            order.remove(self._preferred)
            order.insert(0, self._preferred)
        self._queue = order

    def ask(self) -> Gains | None:
        """The start, then the next unseen neighbour of the incumbent; ``None`` when done."""
        if self._history is None:
            self._seen.add((self.start.k1, self.start.k2))
            return self.start
        while self.stop_reason is None:
            while self._queue:
                move = self._queue.pop(0)
                gains = self._candidate(move)
                if (gains.k1, gains.k2) not in self._seen:
                    self._seen.add((gains.k1, gains.k2))
                    self._last = move
                    return gains
            self._resize()
        return None

    def _resize(self) -> None:
        """No neighbour improved: halve the steps around a good run, double them otherwise."""
        assert self._history is not None
        good = self._history.steps[self._centre].run.good_run
        self._preferred = None
        if not good and min(self._step) >= MAX_STEP:
            self.stop_reason = "no good run within a factor of 10 in either gain"
            return
        factor = 0.5 if good else 2.0
        self._step = [min(s * factor, MAX_STEP) for s in self._step]
        self.moves.append("shrink" if good else "expand")
        if max(self._step) < MIN_STEP:
            self.stop_reason = "converged: both steps below 2 %"
        else:
            self._poll()

    def tell(self, history: History) -> None:
        """Move the centre to the incumbent when its score now beats the centre's.

        Usually the incumbent is the run just made; a re-scoring (new minima) can also make an
        older run the best. Ties (all runs scoring 0 while none is good) keep the centre.
        """
        self._history = history
        best = history.best_index()
        if self._centre < 0:
            self._centre = best
            self._poll()
            return
        if best != self._centre and history.scores[best] > history.scores[self._centre]:
            self._centre = best
            if best == len(history) - 1:
                self._preferred = self._last
            self.moves.append("move")
            self._poll()


@dataclass(frozen=True)
class Refinement:
    """What ``predict --refine N`` found: the best gains and what they cost.

    Attributes:
        budget: The most simulations allowed (N, the start included).
        result: The search; its history holds every run and its final score, and its first
            step is the start (clipped to the box and rounded).
        best_row: The stored ``runs`` row of the answer (every metric).
    """

    budget: int
    result: SearchResult
    best_row: dict[str, Any]

    @property
    def start(self) -> Gains:
        """The gains of simulation 1."""
        return self.result.history.steps[0].proposal

    @property
    def start_score(self) -> float:
        """The start's score among the refinement's runs (the scale of the answer's score)."""
        return float(self.result.history.scores[0])

    def as_dict(self) -> dict[str, Any]:
        """The keys ``predict --refine --json`` sets in its object (k1, k2: the answer's)."""
        result, row = self.result, self.best_row
        metrics = {key: row[key] for key in REFINE_METRICS if key in row}
        start = self.start
        return {
            "k1": result.best.k1,
            "k2": result.best.k2,
            "run_id": result.best.run_id,
            "solver": row.get("solver"),
            "outcome": result.outcome,
            **metrics,
            "good_run": result.found_good,
            "simulations": result.simulations,
            "new_runs": result.new_runs,
            "refine_budget": self.budget,
            "start_k1": start.k1,
            "start_k2": start.k2,
            "start_outcome": result.history.steps[0].run.status,
            "start_score": self.start_score,
            "score": result.best.score,
            "stop_reason": result.stop_reason,
        }


#: Metrics of the answer's stored run that ``predict --refine --json`` reports.
REFINE_METRICS = (
    "min_clearance",
    "collided",
    "min_h",
    "end_error",
    "reached",
    "finite",
    "ctrl_effort",
    "ctrl_effort_dyn",
    "track_sep",
    "qp_active_fraction",
    "max_velocity_ratio",
    "max_effort_ratio",
)


def refine(
    evaluator: Evaluator,
    r_o: float,
    start: Gains,
    budget: int,
    *,
    space: SearchSpace | None = None,
    effort: str = "ctrl_effort",
    progress: Callable[[Step, History], None] | None = None,
) -> SearchResult:
    """Pattern search from ``start`` at ``r_o``, at most ``budget`` simulations (start included).

    Raises:
        ConfigError: ``budget`` is not a whole number ≥ 1.
    """
    checked = check_refine_budget(budget)
    strategy = PatternSearch(start, space if space is not None else SearchSpace())
    return run_search(strategy, evaluator, r_o, budget=checked, effort=effort, progress=progress)


def check_refine_budget(budget: int) -> int:
    """The refinement budget N must be a whole number ≥ 1 (raises :class:`ConfigError`)."""
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ConfigError(
            f"{{refine}} needs a whole number of simulations ≥ 1, got {budget!r}",
            field="refine",
            value=budget,
        )
    return budget


def refine_in_store(
    store: Store,
    scenario: Scenario,
    solver: str,
    r_o: float,
    start: Gains,
    budget: int,
    *,
    space: SearchSpace | None = None,
    progress: Callable[[Step, History], None] | None = None,
) -> Refinement:
    """:func:`refine` with every simulation stored in ``store`` (a ``search:refine`` sweep).

    Rerunning the same refinement reuses the stored runs (same gains, same run ids): it spends
    no new simulation, writes nothing (no second ``sweeps`` row) and returns the same answer;
    an interrupted one resumes its sweep.
    """
    from .build_dataset import _ReplayingEvaluator
    from .evaluate import SimulationEvaluator

    checked = check_refine_budget(budget)
    evaluator = _ReplayingEvaluator(
        SimulationEvaluator(
            store,
            scenario,
            solver,
            strategy="refine",
            settings={"budget": checked, "start_k1": start.k1, "start_k2": start.k2},
        )
    )
    result = refine(evaluator, r_o, start, checked, space=space, progress=progress)
    evaluator.close()
    best_row = store.runs_by_id([result.best.run_id])[result.best.run_id]
    return Refinement(checked, result, best_row)
