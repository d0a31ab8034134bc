"""A sampled sweep: every gain pair of a grid on the same N sampled plants (paired draws).

``cbfsweep run --grid G --samples N --seed S`` sweeps the grid in its scenario (the *nominal*
plant, a grid sweep as without ``--samples``) and in N more scenarios: sample i (0 ≤ i < N)
is the nominal scenario whose ``[scenario.plant]`` takes the values
:meth:`~cbfsweep.core.uncertainty.Uncertainty.sample` draws for (S, i) from the
``[uncertainty]`` table. Every gain pair meets the same N plants (common random numbers), so
two pairs are compared on identical draws, and a sample is a run like any other: its own
run id (its scenario's hash holds the sampled plant), resumed, run on Dask and exported as a
grid's runs are.

The points are swept through the family machinery (:func:`~cbfsweep.pipeline.family.sweep_family`):
one ``sweeps`` row per point; a sample point's sweep is named ``sample:<grid>``
(:data:`~cbfsweep.results.score.SAMPLE_SWEEP_PREFIX`, so its runs are never grid runs of a
training table) and its scenario is recorded in ``plant_samples`` with the nominal
scenario's hash, S and i. A grid with scenario axes is sampled at every point.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

from ..core.cbf import AUTO
from ..core.config import Scenario, scenario_hash
from ..core.uncertainty import Uncertainty
from ..exceptions import ConfigError
from ..results.score import SAMPLE_SWEEP_PREFIX
from .family import FamilyPlan, SampleTag, plan_family
from .grids import Grid, ScenarioPoint
from .sweep import Execution, plan_runs

#: Most samples one sampled sweep may draw (each multiplies the grid's runs).
MAX_SAMPLES = 100_000
#: Largest seed accepted (numpy's SeedSequence takes any non-negative integer; this keeps the
#: seed an SQLite INTEGER).
MAX_SEED = 2**63 - 1


@dataclass(frozen=True)
class Samples:
    """N sampled plants drawn from an uncertainty table with one seed.

    Attributes:
        uncertainty: What is uncertain (the ``[uncertainty]`` table).
        n: How many samples, ≥ 1.
        seed: The seed of every draw, ≥ 0.
    """

    uncertainty: Uncertainty
    n: int
    seed: int = 0

    def __post_init__(self) -> None:
        if (
            isinstance(self.n, bool)
            or not isinstance(self.n, int)
            or not 1 <= self.n <= MAX_SAMPLES
        ):
            raise ConfigError(
                f"{{samples}} must be a whole number from 1 to {MAX_SAMPLES}, got {self.n!r}",
                field="samples",
                value=self.n,
            )
        if (
            isinstance(self.seed, bool)
            or not isinstance(self.seed, int)
            or not (0 <= self.seed <= MAX_SEED)
        ):
            raise ConfigError(
                f"{{seed}} must be a whole number from 0 to 2**63 - 1, got {self.seed!r}",
                field="seed",
                value=self.seed,
            )

    def scenario(self, nominal: Scenario, index: int) -> Scenario:
        """Sample ``index``'s scenario: ``nominal`` with the sampled plant."""
        return self.uncertainty.scenario(nominal, self.uncertainty.sample(self.seed, index))

    def tags(self, nominal: Scenario) -> list[tuple[Scenario, SampleTag]]:
        """Every sample's scenario with what ``plant_samples`` records of it."""
        base = scenario_hash(nominal)
        text = json.dumps(self.uncertainty.as_dict(), sort_keys=True)
        out = []
        for index in range(self.n):
            sampled = self.scenario(nominal, index)
            out.append((sampled, SampleTag(base, self.seed, index, text)))
        return out


def plan_samples(
    grid: Grid,
    base: Scenario,
    samples: Samples,
    solver: str = AUTO,
    *,
    execution: Execution = Execution(),
) -> FamilyPlan:
    """Check every run of a sampled sweep: each scenario point, then its N samples.

    Nothing is simulated or written. The points are in order: a grid point (nominal), its
    samples 0..N-1, the next grid point, ...

    Raises:
        ConfigError: A point or a sampled plant is not a valid scenario, or
            :func:`~cbfsweep.pipeline.sweep.plan_runs` refuses one.
    """
    nominal = plan_family(grid, base, solver, execution=execution)
    specs = grid.specs()
    points: list[ScenarioPoint] = []
    plans = []
    tags: list[SampleTag | None] = []
    for point, plan in zip(nominal.points, nominal.plans, strict=True):
        points.append(point)
        plans.append(plan)
        tags.append(None)
        for index, (sampled, tag) in enumerate(samples.tags(point.scenario)):
            try:
                plans.append(plan_runs(sampled, specs, nominal.solver, execution=execution))
            except ConfigError as exc:
                raise exc.prefixed(f"sample {index} of seed {samples.seed}: ") from None
            points.append(ScenarioPoint(sampled, {}))
            tags.append(tag)
    return replace(nominal, points=tuple(points), plans=tuple(plans), samples=tuple(tags))


def sample_sweep_name(grid_name: str) -> str:
    """The ``sweeps.grid_name`` of a sample point of grid ``grid_name``."""
    return SAMPLE_SWEEP_PREFIX + grid_name


__all__ = ["MAX_SAMPLES", "MAX_SEED", "Samples", "plan_samples", "sample_sweep_name"]
