"""Guided searches for the best ECBF gains of one obstacle radius, measured in simulations.

Every strategy sits behind one small ask/tell interface (:class:`Strategy`): ``ask()`` proposes
the next gains (κ1, κ2) or ``None`` when it has finished, and ``tell(history)`` hands it the
whole history after that proposal was run and *every* run of the search re-scored (the paper's
Algorithm 1 re-scores "this and all previous runs" after each simulation; the score of
:mod:`cbfsweep.results.score` is normalised by minima over the good runs seen so far, so earlier
scores
change as runs arrive).

Proposals are answered by an :class:`Evaluator`: either by simulating them as ordinary runs of
the results database (:class:`cbfsweep.search.evaluate.SimulationEvaluator`: same run ids as a
grid run with the same scenario, solver and gains, so a grid reuses them and vice versa) or from
an existing sweep (:class:`cbfsweep.search.oracle.GridOracle`: nearest grid point in log-κ space).

Cost is counted in *simulations*: distinct proposals, i.e. the runs a real search simulates.
A proposal repeating earlier gains costs nothing (same run id: the database reuses the run).
In oracle mode the count is the same (distinct proposed gains, not distinct grid points), so an
oracle benchmark costs what the real search would; two proposals answered by one grid point
are two simulations.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
import pandas as pd

from ..exceptions import ConfigError
from ..pipeline.dataset import DATASET_COLUMNS
from ..results.score import rank_runs
from .history import Evaluator, Gains, History, RunRow, SearchSpace, Step, round_gain

if TYPE_CHECKING:
    from .greedy import GreedyParams

logger = logging.getLogger(__name__)

#: Names accepted by :func:`make_strategy` (and ``cbfsweep search --strategy``).
STRATEGIES = ("greedy", "random", "tpe", "cmaes")
#: Runs per radius of the paper grid (14 values of κ1 × 14 of κ2).
PAPER_GRID_RUNS = 196
#: Budget of the strategies that have no stopping rule of their own: a quarter of the runs
#: per radius of the paper grid (49).
DEFAULT_BUDGET = PAPER_GRID_RUNS // 4
#: A search stops after this many proposals per unit of budget even if most were repeats.
PROPOSALS_PER_SIMULATION = 20


class Strategy(Protocol):
    """The ask/tell interface every search strategy implements."""

    name: str

    def ask(self) -> Gains | None:
        """The next gains to run, or ``None`` when the strategy has finished."""
        ...

    def tell(self, history: History) -> None:
        """The answer to the last ``ask``: ``history.steps[-1]``, all steps re-scored."""
        ...


@dataclass(frozen=True)
class Incumbent:
    """The best run known after some number of simulations (scored over the search's runs)."""

    simulations: int
    run_id: str
    k1: float
    k2: float
    score: float


@dataclass(frozen=True)
class SearchResult:
    """What a search found and what it cost.

    Attributes:
        r_o: Obstacle radius [m].
        strategy: Strategy name.
        best: The incumbent at the end, scored over all runs of the search.
        simulations: Distinct proposals (what a real search simulates).
        distinct_runs: Distinct runs that answered (grid points in oracle mode).
        new_runs: Runs simulated for this search (0 in oracle mode or when all were stored).
        proposals: Proposals answered (≥ simulations: repeats are free).
        stop_reason: Why the search ended.
        trace: The incumbent after each new simulation, as it was known at that time.
        history: Every step and its final score.
    """

    r_o: float
    strategy: str
    best: Incumbent
    simulations: int
    distinct_runs: int
    new_runs: int
    proposals: int
    stop_reason: str
    trace: tuple[Incumbent, ...]
    history: History

    @property
    def outcome(self) -> str:
        return self.history.steps[self.history.best_index()].run.status

    @property
    def found_good(self) -> bool:
        """Whether the best run is a good run (collision-free, reached, finite)."""
        return self.history.steps[self.history.best_index()].run.good_run


def check_budget(budget: int | None) -> int | None:
    """Validate a budget of simulations (``None``: only the strategy's own stopping rule)."""
    if budget is None:
        return None
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ConfigError(f"budget must be a whole number of simulations ≥ 1, got {budget!r}")
    return budget


def run_search(
    strategy: Strategy,
    evaluator: Evaluator,
    r_o: float,
    *,
    budget: int | None = None,
    effort: str = "ctrl_effort",
    max_proposals: int | None = None,
    progress: Callable[[Step, History], None] | None = None,
) -> SearchResult:
    """Ask, evaluate, re-score, tell, until the strategy stops or the budget is spent.

    Args:
        strategy: The search.
        evaluator: Answers proposals (simulation or oracle).
        r_o: Obstacle radius [m].
        budget: Most simulations (distinct proposals) to spend; ``None``: no limit.
        effort: Effort column of the score (``ctrl_effort`` or ``ctrl_effort_dyn``).
        max_proposals: Most proposals (repeats included); default
            ``PROPOSALS_PER_SIMULATION × budget`` (or ``× PAPER_GRID_RUNS`` without a budget).
        progress: Called after each step with the step and the history.
    """
    budget = check_budget(budget)
    if max_proposals is None:
        max_proposals = PROPOSALS_PER_SIMULATION * (
            budget if budget is not None else PAPER_GRID_RUNS
        )
    history = History(effort)
    cache: dict[tuple[float, float], RunRow] = {}
    trace: list[Incumbent] = []
    stop_reason = "the strategy stopped"
    while True:
        if budget is not None and history.simulations >= budget:
            stop_reason = f"budget of {budget} simulations spent"
            break
        if len(history) >= max_proposals:
            stop_reason = f"{max_proposals} proposals answered"
            break
        proposal = strategy.ask()
        if proposal is None:
            stop_reason = getattr(strategy, "stop_reason", None) or stop_reason
            break
        key = (proposal.k1, proposal.k2)
        row = cache.get(key)
        if row is None:
            row = cache[key] = evaluator.evaluate(r_o, [proposal])[0]
        step = history.append(proposal, row)
        logger.debug(
            "%s r_o=%g: proposal (%g, %g) -> run (%g, %g) %s, score %.4f",
            strategy.name,
            r_o,
            proposal.k1,
            proposal.k2,
            row.k1,
            row.k2,
            row.status,
            history.scores[-1],
        )
        if step.new:
            trace.append(_incumbent(history))
        if progress is not None:
            progress(step, history)
        strategy.tell(history)
    if not history.steps:
        raise ConfigError(f"strategy {strategy.name} proposed nothing")
    return SearchResult(
        r_o=float(r_o),
        strategy=strategy.name,
        best=_incumbent(history),
        simulations=history.simulations,
        distinct_runs=len(history.run_ids),
        new_runs=sum(1 for s in history.steps if s.new and s.run.fresh),
        proposals=len(history),
        stop_reason=stop_reason,
        trace=tuple(trace),
        history=history,
    )


def _incumbent(history: History) -> Incumbent:
    k = history.best_index()
    run = history.steps[k].run
    return Incumbent(history.simulations, run.run_id, run.k1, run.k2, float(history.scores[k]))


def training_table(results: Sequence[SearchResult], top_k: int = 5) -> pd.DataFrame:
    """The training table (``cbfsweep dataset``'s format) of searches, one per radius.

    For each search, its ``top_k`` best distinct good runs by their score among the search's
    own runs (the scores Algorithm 1 works with), ranked by :func:`cbfsweep.results.score.rank_runs`
    (as ``cbfsweep dataset``). Columns ``r_o, k1, k2, score, rank``.
    """
    if isinstance(top_k, bool) or not isinstance(top_k, int) or top_k < 1:
        raise ConfigError(f"top-k must be a positive integer, got {top_k!r}")
    frames = []
    for result in results:
        history = result.history
        runs = pd.DataFrame(
            {
                "run_id": [s.run.run_id for s in history.steps],
                "status": [s.run.status for s in history.steps],
                "good_run": [s.run.good_run for s in history.steps],
                "k1": [s.run.k1 for s in history.steps],
                "k2": [s.run.k2 for s in history.steps],
                "score": history.scores[: len(history)],
            }
        ).drop_duplicates("run_id")
        ranked = rank_runs(runs).head(top_k)
        frames.append(ranked.assign(r_o=result.r_o).loc[:, list(DATASET_COLUMNS)])
    if not frames:
        return pd.DataFrame(columns=list(DATASET_COLUMNS))
    table = pd.concat(frames, ignore_index=True)
    return table.astype({"r_o": float, "k1": float, "k2": float, "score": float, "rank": int})


def make_strategy(
    name: str,
    *,
    space: SearchSpace | None = None,
    seed: int = 0,
    params: GreedyParams | None = None,
) -> Strategy:
    """Build a strategy by name (``greedy``, ``random``, ``tpe``, ``cmaes``).

    ``params`` are Algorithm 1's parameters (greedy only; ``None``: the documented defaults);
    ``seed`` drives the stochastic strategies.
    """
    space = space if space is not None else SearchSpace()
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed must be a whole number ≥ 0, got {seed!r}")
    if name not in STRATEGIES:
        raise ConfigError(f"unknown strategy {name!r}; available: {', '.join(STRATEGIES)}")
    if name == "greedy":
        from .greedy import GreedyParams, GreedySearch

        return GreedySearch(params if params is not None else GreedyParams(), space)
    if name == "random":
        from .random_search import RandomSearch

        return RandomSearch(space, np.random.default_rng(seed))
    from .optuna_search import OptunaSearch

    return OptunaSearch(name, space, seed)


__all__ = [
    "DEFAULT_BUDGET",
    "PAPER_GRID_RUNS",
    "STRATEGIES",
    "Evaluator",
    "Gains",
    "History",
    "Incumbent",
    "RunRow",
    "SearchResult",
    "SearchSpace",
    "Step",
    "Strategy",
    "check_budget",
    "make_strategy",
    "round_gain",
    "run_search",
    "training_table",
]
