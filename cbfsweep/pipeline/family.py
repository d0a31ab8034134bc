"""A scenario family swept: every scenario point of a grid, r_o × gains at each.

A grid with scenario axes (``[grid.scenario]``, ``docs/grids.md``) is swept one point at a
time through the one sweep engine (:func:`~cbfsweep.pipeline.sweep.plan_runs`, then
:func:`~cbfsweep.pipeline.sweep.execute`): each point is a ``sweeps`` row of its own (grid
name and ``grid_json`` of the family, the point's scenario), so a rerun resumes it and finds
its runs by their content-derived ids. Before its runs, each point's feature values are
stored with its scenario (``scenario_features``). One progress callback sees the whole family.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, replace
from typing import Any

from ..core.cbf import AUTO
from ..core.config import Scenario, scenario_hash
from ..exceptions import ConfigError
from ..results.score import SAMPLE_SWEEP_PREFIX
from ..results.store import Store
from .grids import Grid, ScenarioPoint, scenario_points
from .sweep import (
    Execution,
    NewSweep,
    ProgressCallback,
    RunPlan,
    Storing,
    SweepProgress,
    SweepSummary,
    execute,
    plan_runs,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SampleTag:
    """What ``plant_samples`` records of a sampled plant's scenario
    (:mod:`cbfsweep.pipeline.samples`).

    Attributes:
        nominal_hash: The scenario it was drawn around.
        seed: The seed of the draw.
        index: The sample's index.
        uncertainty_json: The ``[uncertainty]`` table it was drawn from (JSON).
    """

    nominal_hash: str
    seed: int
    index: int
    uncertainty_json: str


@dataclass(frozen=True)
class FamilyPlan:
    """Every point of a family checked and identified: what :func:`plan_family` returns.

    Attributes:
        grid: The grid (its ``scenario_axes`` give the points).
        points: The scenario points, in :func:`~cbfsweep.pipeline.grids.scenario_points` order.
        plans: The :class:`RunPlan` of each point (the grid's runs in its scenario).
        samples: Empty, or per point its :class:`SampleTag` (None: a grid point, swept under
            the grid's name; a tag: a sampled plant, swept as ``sample:<grid>``).
    """

    grid: Grid
    points: tuple[ScenarioPoint, ...]
    plans: tuple[RunPlan, ...]
    samples: tuple[SampleTag | None, ...] = ()

    @property
    def total(self) -> int:
        """Distinct runs of the whole family."""
        return sum(len(plan.unique) for plan in self.plans)

    @property
    def solver(self) -> str:
        return self.plans[0].solver

    @property
    def execution(self) -> Execution:
        return self.plans[0].execution

    def with_scheduler(self, scheduler: Any) -> FamilyPlan:
        """The same family run on ``scheduler`` (a ``distributed.Client``)."""
        return replace(self, plans=tuple(p.with_scheduler(scheduler) for p in self.plans))


def plan_family(
    grid: Grid, base: Scenario, solver: str = AUTO, *, execution: Execution = Execution()
) -> FamilyPlan:
    """Check every point of ``grid`` and its runs; nothing is simulated or written.

    Raises:
        ConfigError: A point is not a valid scenario, or :func:`plan_runs` refuses one (an
            obstacle that contains the start pose, an unknown solver, bad jobs or backend).
    """
    points = tuple(scenario_points(grid, base))
    specs = grid.specs()
    plans = []
    for point in points:
        try:
            plans.append(plan_runs(point.scenario, specs, solver, execution=execution))
        except ConfigError as exc:  # ScenarioError too: say which point
            where = ", ".join(f"{name} = {value:g}" for name, value in point.features.items())
            raise exc.prefixed(f"grid {grid.name}: scenario point ({where}): ") from None
        solver = plans[0].solver  # resolved once: every point runs on the same QP path
    return FamilyPlan(grid, points, tuple(plans))


@dataclass(frozen=True)
class FamilySummary:
    """What :func:`sweep_family` did: the whole family, and each point's sweep.

    Attributes:
        summary: The family as one sweep (``sweep_id``: the first point's sweep).
        sweep_ids: The ``sweeps`` row of each point, in point order.
        scenario_hashes: The scenario of each point, in point order.
    """

    summary: SweepSummary
    sweep_ids: tuple[int, ...]
    scenario_hashes: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        return {
            **self.summary.as_dict(),
            "points": len(self.sweep_ids),
            "sweep_ids": list(self.sweep_ids),
            "scenario_hashes": list(self.scenario_hashes),
        }


class _FamilyProgress:
    """Turns each point's :class:`SweepProgress` into the family's."""

    def __init__(self, total: int, reused: int, callback: ProgressCallback | None) -> None:
        self.total, self.reused, self.callback = total, reused, callback
        self.simulated_before = 0
        self.counts_before: Counter[str] = Counter()
        self.last: SweepProgress | None = None

    def __call__(self, state: SweepProgress) -> None:
        self.last = state
        if self.callback is not None:
            counts = self.counts_before + Counter(state.counts)
            self.callback(
                SweepProgress(
                    self.total,
                    self.reused,
                    self.total - self.reused,
                    self.simulated_before + state.simulated,
                    dict(counts),
                )
            )

    def point_done(self, counts: Counter[str], simulated: int) -> None:
        self.counts_before += counts
        self.simulated_before += simulated


def sweep_family(
    store: Store,
    family: FamilyPlan,
    *,
    progress: ProgressCallback | None = None,
    storing: Storing = Storing(),
) -> FamilySummary:
    """Run every run of every point of ``family`` not stored yet; rerun to resume.

    ``progress`` is called with the family's :class:`SweepProgress` (totals over every point)
    at the start and after each run; ``storing``: batches and ``retry_failed``
    (:class:`~cbfsweep.pipeline.plan.Storing`). A point whose runs are all stored and whose
    sweep finished before writes nothing but its features (unchanged).

    Raises:
        StoreError: The database could not be written.
        KeyboardInterrupt: After storing every result received; call again to resume.
    """
    started = time.perf_counter()
    stored = [
        len(store.existing_run_ids(plan.unique, include_failed=not storing.retry_failed))
        for plan in family.plans
    ]
    view = _FamilyProgress(family.total, sum(stored), progress)
    grid_json = family.grid.to_json()
    sweep_ids: list[int] = []
    hashes: list[str] = []
    counts: Counter[str] = Counter()
    reused = simulated = 0
    nothing_to_do = True
    for index, (point, plan) in enumerate(zip(family.points, family.plans, strict=True)):
        tag = family.samples[index] if family.samples else None
        name = family.grid.name
        if tag is None:
            hashes.append(store.add_features(point.scenario, point.features))
            logger.info("point %d of %d: %s", index + 1, len(family.points), point.features)
        else:
            hashes.append(
                store.add_sample(
                    point.scenario, tag.nominal_hash, tag.seed, tag.index, tag.uncertainty_json
                )
            )
            name = SAMPLE_SWEEP_PREFIX + name
            logger.info("point %d of %d: sample %d", index + 1, len(family.points), tag.index)
        result = execute(
            store,
            plan,
            sweep=NewSweep(name, grid_json, reuse_finished=True),
            progress=view,
            storing=storing,
        )
        rows = list({row["run_id"]: row for row in result.rows}.values())
        point_counts = Counter(row["status"] for row in rows)
        view.point_done(point_counts, result.simulated)
        counts += point_counts
        sweep_ids.append(result.sweep_id)
        reused += result.reused
        simulated += result.simulated
        nothing_to_do = nothing_to_do and result.nothing_to_do
    summary = SweepSummary(
        sweep_ids[0],
        family.grid.name,
        family.total,
        reused,
        simulated,
        dict(counts),
        time.perf_counter() - started,
        nothing_to_do=nothing_to_do,
    )
    return FamilySummary(summary, tuple(sweep_ids), tuple(hashes))


def family_hashes(family: FamilyPlan) -> list[str]:
    """The scenario hash of each point, in point order."""
    return [scenario_hash(point.scenario) for point in family.points]


__all__ = [
    "FamilyPlan",
    "FamilySummary",
    "SampleTag",
    "family_hashes",
    "plan_family",
    "sweep_family",
]
