"""``cbfsweep build-dataset``: the training table of a scenario family, built by search.

At every (scenario point × r_o) of a family (a grid file with ``[grid.scenario]`` axes,
docs/grids.md) one search of the chosen strategy runs for real (every proposal simulated, or
reused, as an ordinary run of the database), and the top-k of each search's own runs, ranked as
``cbfsweep dataset`` ranks them, form the table ``cbfsweep dataset`` writes for a family
(:func:`cbfsweep.pipeline.dataset.family_table`): columns ``r_o``, the feature columns,
``scenario_hash``, ``k1``, ``k2``, ``score``, ``rank``. The cost is reported against the
brute-force grid of the same family (points × radii × gain pairs).

**Warm start** (``warm_start="neighbour"``, the default). The searches run in the family's order
(points as :func:`~cbfsweep.pipeline.grids.scenario_points` gives them, r_o fastest). Each one
after the first starts from the best gains of its *nearest finished neighbour*: the earlier
search, with a good answer, nearest in the scaled feature space (every feature and r_o mapped
to [0, 1] by its range over the family; ties to the earlier search). How each strategy starts
from those gains (κ1*, κ2*):

- ``greedy`` (Algorithm 1): line 1 starts at the κ1 row one below κ1*'s, n = row(κ1*) − 1,
  κ2 = 1, instead of κ1 = 1; the rest of the algorithm and its stopping rule are unchanged;
- ``random``: (κ1*, κ2*) is the first proposal, then log-uniform draws as usual;
- ``tpe``: (κ1*, κ2*) is the first trial (``enqueue_trial``);
- ``cmaes``: the first trial, and the distribution is centred on it with a third of the
  default spread.

``warm_start="none"`` runs every search cold (the strategy as ``cbfsweep search`` runs it).

**Resumable.** The proposals of a search depend only on the runs it sees, and every run is
stored under its content-derived id: rerunning the command replays each finished search from
the database (no simulation, no new ``sweeps`` row) and continues an interrupted one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..core.config import Scenario, scenario_hash
from ..exceptions import ConfigError
from ..pipeline.dataset import DATASET_COLUMNS, validate_dataset
from ..pipeline.dataset import family_table as join_features
from ..pipeline.grids import Grid, ScenarioPoint, feature_names, scenario_points
from ..pipeline.table_score import with_score
from ..results.store import Store
from . import (
    Gains,
    History,
    RunRow,
    SearchResult,
    SearchSpace,
    Step,
    Strategy,
    run_search,
    training_table,
)
from .evaluate import SimulationEvaluator, row_from_store
from .modes import SearchSettings
from .robust_search import RobustCount, RobustEvaluator, RobustSearch

#: Values of ``--warm-start``.
WARM_STARTS = ("neighbour", "none")


@dataclass(frozen=True)
class FamilySearch:
    """One search of the family: a scenario point and a radius.

    Attributes:
        index: Position in the family's order (points, then r_o fastest).
        point: The scenario point (scenario and feature values).
        r_o: Obstacle radius [m].
        scenario_hash: The point's scenario hash.
        position: Its features and r_o scaled to [0, 1] by their ranges over the family.
    """

    index: int
    point: ScenarioPoint
    r_o: float
    scenario_hash: str
    position: tuple[float, ...]

    def label(self) -> str:
        features = ", ".join(f"{name} = {value:g}" for name, value in self.point.features.items())
        return f"{features + ', ' if features else ''}r_o = {self.r_o:g} m"


def family_searches(grid: Grid, base: Scenario) -> list[FamilySearch]:
    """Every (scenario point × r_o) of ``grid``, in order, with its scaled position.

    Raises:
        ConfigError: A point is not a valid scenario (:func:`scenario_points`).
    """
    points = scenario_points(grid, base)
    names = feature_names(grid)
    raw = np.array(
        [[point.features[n] for n in names] + [r_o] for point in points for r_o in grid.radii],
        dtype=float,
    ).reshape(len(points) * len(grid.radii), len(names) + 1)
    low, high = raw.min(axis=0), raw.max(axis=0)
    span = np.where(high > low, high - low, 1.0)
    scaled = (raw - low) / span
    searches = []
    for index, (point, r_o) in enumerate((p, r) for p in points for r in grid.radii):
        searches.append(
            FamilySearch(
                index, point, float(r_o), scenario_hash(point.scenario), tuple(scaled[index])
            )
        )
    return searches


def nearest_finished(search: FamilySearch, finished: Sequence[FamilyAnswer]) -> FamilyAnswer | None:
    """The finished search with a good answer nearest ``search`` (ties: the earlier one)."""
    best: tuple[float, int] | None = None
    chosen = None
    here = np.asarray(search.position)
    for answer in finished:
        if not answer.result.found_good:
            continue
        distance = float(np.sum((np.asarray(answer.search.position) - here) ** 2))
        key = (distance, answer.search.index)
        if best is None or key < best:
            best, chosen = key, answer
    return chosen


@dataclass
class _Seeded:
    """``warm`` as the first proposal, then ``inner``'s (random search's warm start)."""

    warm: Gains
    inner: Strategy
    name: str
    _asked: bool = False

    def ask(self) -> Gains | None:
        if not self._asked:
            self._asked = True
            return self.warm
        return self.inner.ask()

    def tell(self, history: History) -> None:
        if len(history) > 1:
            self.inner.tell(history)


def make_warm_strategy(
    settings: SearchSettings, space: SearchSpace, warm: Gains | None
) -> Strategy:
    """The strategy of ``settings`` in ``space``, started from ``warm`` (``None``: cold)."""
    name = settings.strategy
    if name == "greedy":
        from .greedy import GreedySearch

        greedy = GreedySearch(settings.params, space)
        if warm is not None:
            greedy = GreedySearch(
                settings.params, space, start_row=max(greedy.row_of(warm.k1) - 1, 0)
            )
        return greedy
    if name == "random":
        from .random_search import RandomSearch

        plain = RandomSearch(space, np.random.default_rng(settings.seed))
        return plain if warm is None else _Seeded(warm, plain, "random")
    from .optuna_search import OptunaSearch

    return OptunaSearch(name, space, settings.seed, warm=warm)


class _ReplayingEvaluator:
    """A :class:`SimulationEvaluator` that reads stored runs without opening a sweep.

    A rerun of a finished search thus writes nothing (no ``sweeps`` row); a proposal not
    stored yet goes to the simulation evaluator (whose sweep row is then opened once).
    """

    def __init__(self, simulation: SimulationEvaluator) -> None:
        self.simulation = simulation

    def evaluate(self, r_o: float, gains: Sequence[Gains]) -> list[RunRow]:
        from ..results.score import good_mask

        store = self.simulation.store
        ids = [self.simulation.run_id(r_o, g) for g in gains]
        if len(store.existing_run_ids(ids)) < len(set(ids)):
            return self.simulation.evaluate(r_o, gains)
        rows = store.runs_by_id(ids)
        ordered = [rows[i] for i in ids]
        good = good_mask(pd.DataFrame(ordered, columns=["status", "good_run"]))
        return [row_from_store(row, bool(g)) for row, g in zip(ordered, good, strict=True)]

    def close(self) -> None:
        self.simulation.close()


@dataclass(frozen=True)
class FamilyAnswer:
    """One finished search of the family, and where it started."""

    search: FamilySearch
    result: SearchResult
    warm_from: FamilySearch | None = None
    warm: Gains | None = None
    robust: RobustCount | None = None

    @property
    def simulations(self) -> int:
        """Simulations of the search: per distinct gain pair, its nominal run and samples."""
        return self.result.simulations * (1 if self.robust is None else self.robust.runs_per_pair)

    @property
    def new_runs(self) -> int:
        return self.result.new_runs if self.robust is None else self.robust.simulated

    def as_dict(self) -> dict[str, Any]:
        result = self.result
        return {
            **self.search.point.features,
            "r_o": self.search.r_o,
            "scenario_hash": self.search.scenario_hash,
            "k1": result.best.k1,
            "k2": result.best.k2,
            "run_id": result.best.run_id,
            "score": result.best.score,
            "outcome": result.outcome,
            "found_good": result.found_good,
            "simulations": self.simulations,
            "new_runs": self.new_runs,
            "stop_reason": result.stop_reason,
            "warm_from": None if self.warm_from is None else self.warm_from.index,
            "warm_k1": None if self.warm is None else self.warm.k1,
            "warm_k2": None if self.warm is None else self.warm.k2,
        }


@dataclass(frozen=True)
class BuildProgress:
    """What the progress display sees: after each simulation and after each search."""

    finished: int
    total: int
    search: FamilySearch
    simulations: int
    new_runs: int
    step: Step | None = None


@dataclass(frozen=True)
class BuiltDataset:
    """``build-dataset``: every search, the table, and the cost against the brute-force grid.

    Attributes:
        grid: The family.
        settings: The search settings.
        warm_start: ``neighbour`` or ``none``.
        top_k: Runs kept per search.
        answers: One per (scenario point × r_o), in order.
        table: The training table (``dataset``'s columns with the family's features).
        out: Where it was written (``None``: no search found a good run, nothing written).
    """

    grid: Grid
    settings: SearchSettings
    warm_start: str
    top_k: int
    answers: tuple[FamilyAnswer, ...]
    table: pd.DataFrame
    out: Path | None = None
    features: tuple[str, ...] = field(default=())

    @property
    def robust(self) -> RobustSearch | None:
        """The sampled plants of a search by the robust score (None: the paper's score)."""
        return self.settings.robust

    @property
    def simulations(self) -> int:
        """Simulations the searches spent (distinct proposals, and their samples with
        ``robust``; reused runs included)."""
        return sum(a.simulations for a in self.answers)

    @property
    def new_runs(self) -> int:
        """Runs simulated by this call (0 on a rerun)."""
        return sum(a.new_runs for a in self.answers)

    @property
    def grid_runs(self) -> int:
        """Runs of the brute-force grid of the family: points × radii × gain pairs (× the
        nominal plant and the N samples with ``robust``)."""
        return self.grid.total_runs * (1 if self.robust is None else 1 + self.robust.samples.n)

    def as_dict(self) -> dict[str, Any]:
        """``build-dataset --json``."""
        grid = self.grid
        not_good = [a.search.label() for a in self.answers if not a.result.found_good]
        return {
            "family": grid.name,
            "strategy": self.settings.strategy,
            "warm_start": self.warm_start,
            "budget": self.settings.budget,
            "top_k": self.top_k,
            "features": list(self.features),
            "points": grid.n_points,
            "radii": len(grid.radii),
            "gain_pairs": len(grid.gain_pairs),
            "searches": len(self.answers),
            "simulations": self.simulations,
            "new_runs": self.new_runs,
            "grid_runs": self.grid_runs,
            "fraction": self.simulations / self.grid_runs,
            "found_good": len(self.answers) - len(not_good),
            "not_good": not_good,
            "rows": len(self.table),
            "columns": list(self.table.columns),
            "out": None if self.out is None else str(self.out),
            "per_search": [a.as_dict() for a in self.answers],
            "score": "paper" if self.robust is None else "robust",
            **(
                {}
                if self.robust is None
                else {"samples": self.robust.samples.n, "seed": self.robust.samples.seed}
            ),
        }


def search_space_of(grid: Grid) -> SearchSpace:
    """The box the searches of ``grid`` explore: its smallest to its largest gain."""
    gains = [*grid.k1s, *grid.k2s]
    low, high = min(gains), max(gains)
    if not high > low:
        raise ConfigError(
            f"grid {grid.name}: the gains span a single value ({low:g}); a search needs a range"
        )
    return SearchSpace(low, high)


def check_warm_start(warm_start: str) -> str:
    if warm_start not in WARM_STARTS:
        raise ConfigError(f"unknown warm start {warm_start!r}; available: {', '.join(WARM_STARTS)}")
    return warm_start


def build_family_dataset(
    store: Store,
    grid: Grid,
    searches: Sequence[FamilySearch],
    settings: SearchSettings,
    solver: str,
    *,
    top_k: int = 5,
    warm_start: str = "neighbour",
    progress: Callable[[BuildProgress], None] | None = None,
) -> BuiltDataset:
    """Run the search at every (point × r_o) of ``grid`` in ``store``; the table (not written).

    With ``settings.robust``, each proposal also runs on the point's N sampled plants and the search
    ranks by the robust score (:mod:`~cbfsweep.search.robust_search`).

    Raises:
        ConfigError: Bad ``top_k`` or ``warm_start``.
        KeyboardInterrupt: After storing every finished run; call again to resume.
    """
    check_warm_start(warm_start)
    if isinstance(top_k, bool) or not isinstance(top_k, int) or top_k < 1:
        raise ConfigError(
            f"{{top_k}} must be a positive integer, got {top_k!r}", field="top_k", value=top_k
        )
    space = search_space_of(grid)
    add_features = getattr(store, "add_features", None)  # schema 3 (scenario families)
    answers: list[FamilyAnswer] = []
    simulations = new_runs = 0
    for search in searches:
        if add_features is not None:
            add_features(search.point.scenario, search.point.features)
        neighbour = nearest_finished(search, answers) if warm_start == "neighbour" else None
        warm = (
            None if neighbour is None else Gains(neighbour.result.best.k1, neighbour.result.best.k2)
        )
        strategy = make_warm_strategy(settings, space, warm)
        evaluator = _search_evaluator(store, grid, search, settings, (solver, warm_start, warm))
        step_progress = _step_progress(
            progress, search, (len(answers), simulations, new_runs), len(searches), settings.robust
        )
        result = run_search(
            strategy,
            evaluator,
            search.r_o,
            budget=settings.budget,
            effort=settings.effort,
            progress=step_progress,
        )
        evaluator.close()
        count = evaluator.count() if isinstance(evaluator, RobustEvaluator) else None
        answer = FamilyAnswer(
            search, result, None if neighbour is None else neighbour.search, warm, count
        )
        answers.append(answer)
        simulations += answer.simulations
        new_runs += answer.new_runs
        if progress is not None:
            progress(BuildProgress(len(answers), len(searches), search, simulations, new_runs))
    features = feature_names(grid)
    table = with_score(
        family_table(answers, features, top_k), "paper" if settings.robust is None else "robust"
    )
    return BuiltDataset(grid, settings, warm_start, top_k, tuple(answers), table, None, features)


def _search_evaluator(
    store: Store,
    grid: Grid,
    search: FamilySearch,
    settings: SearchSettings,
    how: tuple[str, str, Gains | None],
) -> _ReplayingEvaluator | RobustEvaluator:
    """The evaluator of one search of the family: its runs stored with the warm start
    (``how``: the solver, the warm start and its gains)."""
    solver, warm_start, warm = how
    description = {
        **settings.as_sweep_settings(),
        "family": grid.name,
        "warm_start": warm_start,
        "warm_k1": None if warm is None else warm.k1,
        "warm_k2": None if warm is None else warm.k2,
    }
    if settings.robust is not None:
        return RobustEvaluator(
            store,
            search.point.scenario,
            solver,
            robust=settings.robust,
            strategy=settings.strategy,
            settings=description,
        )
    return _ReplayingEvaluator(
        SimulationEvaluator(
            store,
            search.point.scenario,
            solver,
            strategy=settings.strategy,
            settings=description,
        )
    )


def _step_progress(
    progress: Callable[[BuildProgress], None] | None,
    search: FamilySearch,
    done_before: tuple[int, int, int],
    total: int,
    robust: RobustSearch | None = None,
) -> Callable[[Step, History], None]:
    """The per-step callback of one search: ``done_before`` is (searches, simulations, new
    runs) finished before it, ``total`` the number of searches; with ``robust`` a gain pair
    counts its nominal run and its samples."""

    per_pair = 1 if robust is None else 1 + robust.samples.n  # runs of one gain pair

    def step_progress(step: Step, history: History) -> None:
        if progress is not None:
            fresh = sum(1 for s in history.steps if s.new and s.run.fresh)
            progress(
                BuildProgress(
                    done_before[0],
                    total,
                    search,
                    done_before[1] + history.simulations * per_pair,
                    done_before[2] + fresh * per_pair,
                    step,
                )
            )

    return step_progress


def family_table(
    answers: Sequence[FamilyAnswer], features: Sequence[str], top_k: int
) -> pd.DataFrame:
    """The training table of the searches, in the format ``cbfsweep dataset`` writes.

    Each search contributes its top-k distinct good runs, ranked by
    :func:`cbfsweep.search.training_table` (the ranking of ``cbfsweep dataset``, on the scores
    the search worked with); a search without a good run adds no row. With features, the rows
    get them joined by :func:`cbfsweep.pipeline.dataset.family_table` (columns ``r_o``, the
    features, ``scenario_hash, k1, k2, score, rank``); a grid without scenario axes gives the
    single-scenario table (``r_o, k1, k2, score, rank``).
    """
    frames = []
    for answer in answers:
        part = training_table([answer.result], top_k)
        if not part.empty:
            frames.append(part.assign(scenario_hash=answer.search.scenario_hash))
    if not frames:
        extra = [*features, "scenario_hash"] if features else []
        return pd.DataFrame(columns=["r_o", *extra, *DATASET_COLUMNS[1:]])
    ranked = pd.concat(frames, ignore_index=True)
    if not features:
        return validate_dataset(ranked.loc[:, list(DATASET_COLUMNS)])
    values = pd.DataFrame(
        [[float(a.search.point.features[name]) for name in features] for a in answers],
        columns=list(features),
        index=pd.Index([a.search.scenario_hash for a in answers], name="scenario_hash"),
    )
    values = values[~values.index.duplicated()]
    return join_features(ranked, values)


def brute_force_runs(grid: Grid) -> int:
    """Points × radii × gain pairs of ``grid``."""
    return grid.total_runs


__all__ = [
    "WARM_STARTS",
    "BuildProgress",
    "BuiltDataset",
    "FamilyAnswer",
    "FamilySearch",
    "brute_force_runs",
    "build_family_dataset",
    "family_searches",
    "family_table",
    "make_warm_strategy",
    "nearest_finished",
    "search_space_of",
]
