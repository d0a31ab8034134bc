"""A fixture results database with hand-chosen metrics, for the scoring and dataset tests.

Built with the real schema and :class:`cbfsweep.results.store.Store`, so the queries under test run
against the same tables as on a swept database; no simulation is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cbfsweep.core.config import RunSpec, Scenario, run_id, scenario_hash
from cbfsweep.core.metrics import TRAJECTORY_COLUMNS, Metrics
from cbfsweep.results.records import SweepProvenance
from cbfsweep.results.store import RunRecord, Store


@dataclass(frozen=True)
class FakeRun:
    """One run of the fixture: its gains, status and the metrics the score reads."""

    r_o: float
    k1: float
    k2: float
    status: str = "good"
    ctrl_effort: float = 1800.0
    ctrl_effort_dyn: float = 50.0
    track_sep: float = 0.5


def _metrics(run: FakeRun) -> Metrics:
    collided = run.status == "collided"
    reached = run.status == "good"
    finite = run.status != "diverged"
    return Metrics(
        min_clearance=-0.01 if collided else 0.05,
        collided=collided,
        min_h=-0.001 if collided else 0.01,
        end_error=0.0 if reached else 0.3,
        reached=reached,
        finite=finite,
        good_run=reached and not collided and finite,
        ctrl_effort=run.ctrl_effort,
        ctrl_effort_dyn=run.ctrl_effort_dyn,
        track_sep=run.track_sep,
        qp_active_fraction=0.1,
        qp_failures=0,
        qp_first_failure_t=math.nan,
        max_velocity_ratio=1.0,
        max_effort_ratio=0.4,
        steps=12000,
        wall_time_s=0.5,
    )


def build_db(path: Path, runs: list[FakeRun], scenario: Scenario | None = None) -> Path:
    """A cbfsweep database at ``path`` holding ``runs`` (added to it if it exists)."""
    scenario = scenario or Scenario()
    key = scenario_hash(scenario)
    trajectory = np.zeros((2, len(TRAJECTORY_COLUMNS)))
    with Store.create_or_open(path) as store:
        sweep_id = store.begin_sweep(
            grid_name="fixture",
            grid_json=f'{{"fixture": "{key}"}}',
            scenario=scenario,
            solver="closed-form",
            n_runs=len(runs),
            provenance=SweepProvenance(),
            resume=False,
        )
        records = []
        for run in runs:
            spec = RunSpec(run.r_o, run.k1, run.k2)
            rid = run_id(scenario, spec, "closed-form")
            if run.status == "failed":
                records.append(RunRecord.failed(rid, key, "closed-form", spec, "boom"))
            else:
                records.append(
                    RunRecord(
                        rid, key, "closed-form", spec, run.status, None, _metrics(run), trajectory
                    )
                )
        store.write_results(records, sweep_id)
    return path
