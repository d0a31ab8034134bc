"""What ``cbfsweep search`` and ``cbfsweep compare-search`` do, one function per mode.

Each mode returns a result whose ``as_dict()`` is the command's ``--json`` object (its keys are
the documented ones, docs/cli.md): :func:`search_oracle` and :func:`search_simulated` (one
radius or every radius), :func:`compare_strategies` (the benchmark) and :func:`tune` (Algorithm
1's parameters). A search's answer is measured on the grid's scale by
:func:`cbfsweep.search.compare.measure`, the one place regret is computed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from ..core.config import Scenario
from ..exceptions import ConfigError
from ..results.store import Store
from . import History, SearchResult, Step, make_strategy, run_search, training_table
from .compare import (
    TUNE_GAMMAS,
    TUNE_IS,
    TUNE_JS,
    BenchmarkSettings,
    Trial,
    benchmark,
    greedy_goal,
    grid_context,
    measure,
    summarise,
    tune_greedy,
)
from .greedy import GreedyParams
from .oracle import GridOracle
from .robust_search import RobustCount, RobustEvaluator, RobustSearch

#: How the oracle answers a proposal (printed and in ``--json`` as ``oracle_rule``).
ORACLE_RULE = "each proposal is answered by the grid run of the same r_o nearest in log-κ space"


@dataclass(frozen=True)
class SearchSettings:
    """One search's settings: strategy, budget, seed, Algorithm 1's parameters, score effort.

    ``greedy`` holds Algorithm 1's options as given (``gamma``, ``i``, ``j``, ``ratio``;
    ``None``: the default), recorded so in the search's ``sweeps`` row; :attr:`params` are the
    parameters they give (greedy only). ``robust``: search by the robust score over these
    sampled plants (:mod:`~cbfsweep.search.robust_search`; None: the paper's score).
    """

    strategy: str = "greedy"
    budget: int | None = None
    seed: int = 0
    effort: str = "ctrl_effort"
    greedy: Mapping[str, float | int | None] = field(default_factory=dict)
    robust: RobustSearch | None = None

    def __post_init__(self) -> None:
        unknown = set(self.greedy) - {"gamma", "i", "j", "ratio"}
        if unknown:
            raise ConfigError(f"unknown Algorithm 1 option(s): {', '.join(sorted(unknown))}")
        _ = self.params  # validates them, before any work
        if self.robust is not None and self.robust.settings.effort != self.effort:
            raise ConfigError(
                f"the robust score's effort ({self.robust.settings.effort}) must be the "
                f"search's ({{effort}} {self.effort})",
                field="effort",
                value=self.effort,
            )

    @property
    def params(self) -> GreedyParams:
        """Algorithm 1's parameters (defaults where an option was not given)."""
        return GreedyParams.from_options(**self.greedy)  # type: ignore[arg-type]

    def as_sweep_settings(self) -> dict[str, Any]:
        """What identifies the search in its ``sweeps`` row (``grid_json``)."""
        options = {name: self.greedy.get(name) for name in ("gamma", "i", "j", "ratio")}
        return {"budget": self.budget, "seed": self.seed, **options}

    def run(
        self,
        evaluator: Any,
        r_o: float,
        progress: Callable[[Step, History], None] | None = None,
    ) -> SearchResult:
        """Run this search at ``r_o`` with ``evaluator`` (simulation or oracle)."""
        strategy = make_strategy(self.strategy, seed=self.seed, params=self.params)
        return run_search(
            strategy, evaluator, r_o, budget=self.budget, effort=self.effort, progress=progress
        )


@dataclass(frozen=True)
class RadiusAnswer:
    """A search at one radius; ``trial`` is its answer on the grid's scale (oracle mode);
    ``robust`` what a robust search spent (None: the paper's score, on the nominal plant)."""

    result: SearchResult
    trial: Trial | None = None
    grid_runs: int = 0
    robust: RobustCount | None = None

    @property
    def found_good(self) -> bool:
        return self.result.found_good

    @property
    def simulations(self) -> int:
        """Simulations of the search: per distinct gain pair, its nominal run and its samples."""
        per_pair = 1 if self.robust is None else self.robust.runs_per_pair
        return self.result.simulations * per_pair

    def as_dict(self) -> dict[str, Any]:
        """``search --json`` of one radius."""
        result = self.result
        payload: dict[str, Any] = {
            "r_o": result.r_o,
            "strategy": result.strategy,
            "k1": result.best.k1,
            "k2": result.best.k2,
            "score": result.best.score,
            "simulations": self.simulations,
            "new_runs": result.new_runs if self.robust is None else self.robust.simulated,
            "proposals": result.proposals,
            "run_id": result.best.run_id,
            "outcome": result.outcome,
            "found_good": result.found_good,
            "stop_reason": result.stop_reason,
            "oracle": self.trial is not None,
            "score_kind": "paper" if self.robust is None else "robust",
        }
        if self.robust is not None:
            payload.update(
                {
                    "pairs": result.simulations,
                    "samples": self.robust.samples,
                    "seed": self.robust.seed,
                }
            )
        if self.trial is not None:
            regret = self.trial.regret
            payload.update(
                {
                    "oracle_rule": ORACLE_RULE,
                    "grid_runs": self.grid_runs,
                    "grid_score": self.trial.grid_score,
                    "grid_best": self.trial.grid_best,
                    "regret": None if math.isnan(regret) else regret,
                }
            )
        return payload


@dataclass(frozen=True)
class AllRadiiAnswer:
    """``search --all-radii``: a search per radius and the training table written from them."""

    strategy: str
    oracle: bool
    radii: tuple[RadiusAnswer, ...]
    table: pd.DataFrame
    out: Path | None

    @property
    def simulations(self) -> int:
        return sum(answer.simulations for answer in self.radii)

    @property
    def robust(self) -> RobustCount | None:
        """The first radius's robust count (every radius samples alike), or None."""
        return self.radii[0].robust if self.radii else None

    @property
    def found_good(self) -> bool:
        return all(answer.found_good for answer in self.radii)

    def as_dict(self) -> dict[str, Any]:
        """``search --all-radii --json``."""
        payload: dict[str, Any] = {
            "strategy": self.strategy,
            "oracle": self.oracle,
            "out": None if self.out is None else str(self.out),
            "simulations": self.simulations,
            "radii": [answer.as_dict() for answer in self.radii],
            "score": "paper" if self.robust is None else "robust",
        }
        if self.robust is not None:
            payload.update(samples=self.robust.samples, seed=self.robust.seed)
        return payload


def search_oracle(
    oracle: GridOracle, radii: Sequence[float], settings: SearchSettings
) -> list[RadiusAnswer]:
    """The search at each radius, answered from the grid and measured on the grid's scale."""
    answers = []
    for r_o in radii:
        result = settings.run(oracle, r_o)
        grid = oracle.grid_scores(r_o, settings.effort)
        answers.append(RadiusAnswer(result, measure(result, grid), len(grid)))
    return answers


def search_simulated(
    store: Store,
    scenario: Scenario,
    solver: str,
    radii: Sequence[float],
    settings: SearchSettings,
    progress: Callable[[float], Callable[[Step, History], None] | None] | None = None,
) -> list[RadiusAnswer]:
    """The search at each radius, every proposal simulated (or reused) as a run of ``store``.

    ``progress(r_o)`` gives the step callback of the search at ``r_o`` (or ``None``). With
    ``settings.robust``, each proposal is also run on the sampled plants and scored by the robust
    score (:mod:`~cbfsweep.search.robust_search`).
    """
    from .evaluate import SimulationEvaluator

    robust = settings.robust
    answers = []
    for r_o in radii:
        simulation: SimulationEvaluator | RobustEvaluator
        if robust is None:
            simulation = SimulationEvaluator(
                store,
                scenario,
                solver,
                strategy=settings.strategy,
                settings=settings.as_sweep_settings(),
            )
        else:
            simulation = RobustEvaluator(
                store,
                scenario,
                solver,
                robust=robust,
                strategy=settings.strategy,
                settings=settings.as_sweep_settings(),
            )
        result = settings.run(simulation, r_o, None if progress is None else progress(r_o))
        simulation.close()  # marks the search's sweeps finished (not after Ctrl-C)
        count = simulation.count() if isinstance(simulation, RobustEvaluator) else None
        answers.append(RadiusAnswer(result, robust=count))
    return answers


def write_training_table(
    answers: Sequence[RadiusAnswer], settings: SearchSettings, top_k: int, out: Path, oracle: bool
) -> AllRadiiAnswer:
    """Write the searches' training table to ``out`` (none when no radius has a good run)."""
    from ..pipeline.dataset import write_dataset
    from ..pipeline.table_score import with_score

    table = training_table([answer.result for answer in answers], top_k)
    table = with_score(table, "paper" if settings.robust is None else "robust")
    written: Path | None = out
    if len(table):
        write_dataset(table, out)
    else:  # no radius has a good run: nothing to train on
        written = None
    return AllRadiiAnswer(settings.strategy, oracle, tuple(answers), table, written)


@dataclass(frozen=True)
class Comparison:
    """``compare-search``: every search of the benchmark and what summarises them."""

    trials: tuple[Trial, ...]
    summary: pd.DataFrame
    grid: pd.DataFrame
    greedy_goal: str
    grid_runs_per_r_o: dict[float, int]

    def trials_frame(self) -> pd.DataFrame:
        """One row per search (the CSV of ``compare-search``)."""
        return pd.DataFrame([t.as_row() for t in self.trials])

    def as_dict(self, plot: Path, csv: Path) -> dict[str, Any]:
        """``compare-search --json`` (``plot`` and ``csv``: where the figure and rows went)."""
        return {
            "oracle_rule": ORACLE_RULE,
            "grid_runs_per_r_o": {f"{r:g}": n for r, n in self.grid_runs_per_r_o.items()},
            "summary": self.summary.to_dict("records"),
            "grid": self.grid.to_dict("records"),
            "greedy_goal": self.greedy_goal,
            "plot": str(plot),
            "csv": str(csv),
        }


def compare_strategies(
    oracle: GridOracle,
    strategies: Sequence[str],
    *,
    seeds: int,
    budget: int,
    effort: str,
    params: GreedyParams | None = None,
    progress: Callable[[str], None] | None = None,
) -> Comparison:
    """The benchmark of ``strategies`` on every radius of ``oracle``."""
    settings = BenchmarkSettings(
        strategies=tuple(strategies), seeds=seeds, budget=budget, effort=effort, params=params
    )
    trials = benchmark(oracle, settings, progress=progress)
    return Comparison(
        trials=tuple(trials),
        summary=summarise(trials),
        grid=grid_context(oracle, effort),
        greedy_goal=greedy_goal(trials),
        grid_runs_per_r_o={r: len(oracle.grid_points(r)) for r in oracle.radii},
    )


@dataclass(frozen=True)
class Tuning:
    """``compare-search --tune-greedy``: every tried (γ, i, j) and leave-one-radius-out."""

    ratio: float
    radii: int
    summary: pd.DataFrame
    held_out: pd.DataFrame

    def as_dict(self) -> dict[str, Any]:
        return {
            "tried": {"gamma": list(TUNE_GAMMAS), "i": list(TUNE_IS), "j": list(TUNE_JS)},
            "ratio": self.ratio,
            "summary": self.summary.to_dict("records"),
            "held_out": self.held_out.to_dict("records"),
        }


def tune(oracle: GridOracle, ratio: float, effort: str) -> Tuning:
    """Algorithm 1 for every tried (γ, i, j) on every radius of ``oracle`` (oracle mode)."""
    summary, held_out = tune_greedy(oracle, ratio=ratio, effort=effort)
    return Tuning(ratio, len(oracle.radii), summary, held_out)
