"""Answer proposals by simulating them as ordinary runs of a results database.

Each proposal (κ1, κ2) at r_o becomes the :class:`~cbfsweep.core.config.RunSpec` (r_o, κ1, κ2) and
goes through :func:`cbfsweep.pipeline.sweep.evaluate`, the engine the grid sweep uses: its run id is
:func:`cbfsweep.core.config.run_id` of the scenario, the resolved solver and the gains, so a run a
grid already stored is reused, and a run the search stores is reused by a later grid. The runs
of one search are linked to one ``sweeps`` row named ``search:<strategy>``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd

from ..core.cbf import AUTO, resolve_solver
from ..core.config import RunSpec, Scenario, run_id
from ..results.score import SEARCH_SWEEP_PREFIX, good_mask
from ..results.store import Store
from . import Gains, RunRow

logger = logging.getLogger(__name__)


def row_from_store(row: Mapping[str, Any], good: bool) -> RunRow:
    """A :class:`RunRow` from a stored ``runs`` row and its
    :func:`~cbfsweep.results.score.good_mask`."""
    return RunRow(
        run_id=str(row["run_id"]),
        k1=float(row["k1"]),
        k2=float(row["k2"]),
        status=str(row["status"]),
        good_run=good,
        ctrl_effort=float(row["ctrl_effort"]),
        ctrl_effort_dyn=float(row["ctrl_effort_dyn"]),
        track_sep=float(row["track_sep"]),
    )


class SimulationEvaluator:
    """Runs (or reuses) each proposal in ``store`` under ``scenario`` and ``solver``.

    Args:
        store: An open results database; this process writes to it.
        scenario: The experiment.
        solver: ``auto``, ``closed-form`` or a qpsolvers backend (resolved once, here).
        strategy: Name recorded in the search's ``sweeps`` row (``search:<strategy>``).
        settings: What identifies the search (stored as the sweep's ``grid_json``).
        sweep_name: The ``sweeps`` row's name (default ``search:<strategy>``; a robust
            search's runs of a sampled plant are ``sample:search:<strategy>``).
    """

    def __init__(
        self,
        store: Store,
        scenario: Scenario,
        solver: str = AUTO,
        *,
        strategy: str = "search",
        settings: Mapping[str, Any] | None = None,
        sweep_name: str | None = None,
    ) -> None:
        self.store = store
        self.scenario = scenario
        self.solver = resolve_solver(solver, effort_limits=scenario.torque_limits)
        self.strategy = strategy
        self.settings = dict(settings or {})
        self.sweep_name = sweep_name or f"{SEARCH_SWEEP_PREFIX}{strategy}"
        self.sweep_id: int | None = None
        self.simulated = 0

    def run_id(self, r_o: float, gains: Gains) -> str:
        """The run id (and database key) of ``gains`` at ``r_o``."""
        return run_id(self.scenario, RunSpec(r_o, gains.k1, gains.k2), self.solver)

    def _sweep(self, r_o: float) -> int:
        if self.sweep_id is None:
            from ..pipeline.sweep import start_sweep

            description = {"search": self.strategy, "r_o": r_o, **self.settings}
            self.sweep_id = start_sweep(
                self.store,
                name=self.sweep_name,
                grid_json=json.dumps(description, sort_keys=True, separators=(",", ":")),
                scenario=self.scenario,
                solver=self.solver,
                n_runs=int(self.settings.get("budget") or 0),
                jobs=1,
            )
        return self.sweep_id

    def evaluate(self, r_o: float, gains: Sequence[Gains]) -> list[RunRow]:
        from ..pipeline.sweep import Execution, Storing, execute, plan_runs

        specs = [RunSpec(r_o, g.k1, g.k2) for g in gains]
        plan = plan_runs(self.scenario, specs, self.solver, execution=Execution(jobs=1))
        ids = plan.run_ids  # computed once, in the plan
        stored = self.store.existing_run_ids(ids)
        rows = execute(
            self.store, plan, sweep=self._sweep(r_o), storing=Storing(commit_every=0.0)
        ).rows
        good = good_mask(pd.DataFrame(rows, columns=["status", "good_run"]))
        out = []
        for rid, row, is_good in zip(ids, rows, good, strict=True):
            fresh = rid not in stored
            self.simulated += int(fresh)
            out.append(dataclasses.replace(row_from_store(row, bool(is_good)), fresh=fresh))
        return out

    def close(self) -> None:
        """Mark the search's sweep finished (if it ran anything)."""
        if self.sweep_id is not None:
            self.store.finish_sweep(self.sweep_id)
