"""A search by the robust score: each proposal run in the nominal plant and on N sampled plants.

``cbfsweep search --robust --samples N --seed S``: every gain pair a strategy proposes is
simulated in the scenario (the *nominal* plant, a run of a ``search:<strategy>`` sweep, as
without ``--robust``) and in the N scenarios of :class:`~cbfsweep.pipeline.samples.Samples`
(sample i: the draw (S, i) of the ``[uncertainty]`` table, the same for every pair: common
random numbers). A sample's run is stored as a sampled sweep's are: its scenario recorded in
``plant_samples`` with the nominal scenario's hash, S and i, its run linked to a sweep named
``sample:search:<strategy>`` (never a grid run), so ``cbfsweep score --robust`` over the
database judges the same runs and the nominal ranking never sees them. A sampled sweep of the
same scenario, seed and table already holds the same runs (the same run ids), and a rerun of
the search simulates nothing new.

What the search is told of a pair is its row of the robust table
(:func:`~cbfsweep.results.robust.robust_pairs` over the search's pairs so far): ``good_run``
is robust-good, the effort and the tracking separation are the means over its samples, so the
history's score (:class:`~cbfsweep.search.History`, the paper's formula with the minima over
the robust-good pairs of the search) is the robust score of docs/scoring.md, re-scored after
every proposal.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..core.cbf import AUTO
from ..core.config import Scenario, scenario_hash
from ..exceptions import ConfigError
from ..pipeline.samples import Samples
from ..results.robust import RobustSettings, robust_pairs
from ..results.score import SAMPLE_SWEEP_PREFIX, SEARCH_SWEEP_PREFIX
from ..results.store import Store
from .evaluate import SimulationEvaluator
from .history import Gains, RunRow

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RobustSearch:
    """What a robust search samples and how it judges the samples.

    Attributes:
        samples: The N sampled plants (uncertainty table, N, seed).
        settings: How a sample is judged (alpha, margin, effort, safety); its effort must be
            the search's.
    """

    samples: Samples
    settings: RobustSettings = field(default_factory=RobustSettings)

    def __post_init__(self) -> None:
        if not isinstance(self.samples, Samples):
            raise ConfigError(
                f"{{samples}} must be sampled plants (Samples), got {self.samples!r}",
                field="samples",
                value=self.samples,
            )

    def as_sweep_settings(self) -> dict[str, Any]:
        """What a robust search adds to its ``sweeps`` rows (``grid_json``)."""
        return {
            "samples": self.samples.n,
            "samples_seed": self.samples.seed,
            "uncertainty": self.samples.uncertainty.as_dict(),
            "alpha": self.settings.alpha,
            "margin": self.settings.margin,
        }


@dataclass(frozen=True)
class RobustCount:
    """What a robust search at one radius spent (:mod:`~cbfsweep.search.robust_search`).

    Attributes:
        samples: Sampled plants per gain pair (N).
        seed: The seed of their draws.
        runs_per_pair: Simulations of one gain pair: its nominal run and its N samples.
        simulated: Runs simulated for the search (nominal and sampled; 0 when all were stored).
    """

    samples: int
    seed: int
    runs_per_pair: int
    simulated: int


class RobustEvaluator:
    """Runs (or reuses) each proposal in the nominal plant and on the N sampled plants.

    Args:
        store: An open results database; this process writes to it.
        scenario: The nominal scenario.
        solver: ``auto``, ``closed-form`` or a qpsolvers backend.
        robust: The samples and how they are judged.
        strategy: Name recorded in the sweeps' names.
        settings: What identifies the search (the sweeps' ``grid_json``).
    """

    def __init__(
        self,
        store: Store,
        scenario: Scenario,
        solver: str = AUTO,
        *,
        robust: RobustSearch,
        strategy: str = "search",
        settings: Mapping[str, Any] | None = None,
    ) -> None:
        self.store = store
        self.robust = robust
        self.nominal_hash = scenario_hash(scenario)
        described = {**(settings or {}), **robust.as_sweep_settings()}
        self.nominal = SimulationEvaluator(
            store, scenario, solver, strategy=strategy, settings=described
        )
        self.tags = robust.samples.tags(scenario)
        sample_name = f"{SAMPLE_SWEEP_PREFIX}{SEARCH_SWEEP_PREFIX}{strategy}"
        self.sampled = [
            SimulationEvaluator(
                store,
                sampled,
                solver,
                strategy=strategy,
                settings={**described, "sample": tag.index},
                sweep_name=sample_name,
            )
            for sampled, tag in self.tags
        ]
        self._registered = False
        self.nominal_ids: set[str] = set()
        self.sample_ids: set[str] = set()

    @property
    def simulated(self) -> int:
        """Runs simulated so far (nominal and sampled), not reused from the database."""
        return self.nominal.simulated + sum(e.simulated for e in self.sampled)

    @property
    def runs_per_pair(self) -> int:
        """Simulations of one gain pair: its nominal run and its N samples."""
        return 1 + len(self.sampled)

    def _register_samples(self) -> None:
        """Record every sample's scenario in ``plant_samples`` (once, before its first run)."""
        if self._registered:
            return
        for sampled, tag in self.tags:
            self.store.add_sample(
                sampled, tag.nominal_hash, tag.seed, tag.index, tag.uncertainty_json
            )
        self._registered = True

    def evaluate(self, r_o: float, gains: Sequence[Gains]) -> list[RunRow]:
        """One row per proposal: its nominal run's id and status, its robust summary."""
        nominal = self.nominal.evaluate(r_o, gains)  # stores the nominal scenario first
        self._register_samples()
        fresh = [row.fresh for row in nominal]
        for evaluator in self.sampled:
            for k, row in enumerate(evaluator.evaluate(r_o, gains)):
                self.sample_ids.add(row.run_id)
                fresh[k] = fresh[k] or row.fresh
        self.nominal_ids.update(row.run_id for row in nominal)
        table = robust_pairs(
            self.store,
            self.nominal_hash,
            self.sample_ids,
            self.nominal_ids,
            self.robust.settings,
        )
        by_nominal = {str(row["nominal_run_id"]): row for row in table.to_dict("records")}
        out = []
        for row, is_fresh in zip(nominal, fresh, strict=True):
            pair = by_nominal.get(row.run_id)
            if pair is None:  # no sample of the pair is stored: nothing to judge it on
                raise ConfigError(f"run {row.run_id}: no sample run of its gains was stored")
            effort = float(pair["mean_effort"])
            out.append(
                dataclasses.replace(
                    row,
                    good_run=bool(pair["robust_good"]),
                    ctrl_effort=effort,
                    ctrl_effort_dyn=effort,
                    track_sep=float(pair["mean_track_sep"]),
                    fresh=is_fresh,
                )
            )
        return out

    def count(self) -> RobustCount:
        """What the search spent so far."""
        samples = self.robust.samples
        return RobustCount(samples.n, samples.seed, self.runs_per_pair, self.simulated)

    def close(self) -> None:
        """Mark the search's sweeps finished (those that ran anything)."""
        self.nominal.close()
        for evaluator in self.sampled:
            evaluator.close()
