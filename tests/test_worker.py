"""The worker side of a sweep (``pipeline/worker.py``): what a task returns for each run.

The simulator is a stand-in, so that only the task's own rules are under test: a task whose
run stamp is not the worker's (a worker of another cbfsweep or ``SIMULATION_VERSION``, which
would store rows under run ids it does not compute) becomes ``failed`` records of the planned
ids without simulating anything, a run that raises becomes a ``failed`` record of its planned
id, and a batch that raises is simulated again run by run.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cbfsweep.core import run_spec
from cbfsweep.core.config import RunSpec, Scenario, run_stamp
from cbfsweep.pipeline import worker

RAISES = RunSpec(0.2, 10.0, 10.0)
ELSEWHERE = RunSpec(0.3, 10.0, 10.0)
SOLVER = "closed-form"


class _StandIn:
    """``run_planned``: a batch with ``RAISES`` raises; every other run comes back good,
    under the run id it was given. ``calls``: the run ids of each call."""

    def __init__(self) -> None:
        self.calls: list[list[str]] = []

    def run_planned(self, items: list[tuple[str, RunSpec]]) -> list[SimpleNamespace]:
        self.calls.append([rid for rid, _ in items])
        if any(spec == RAISES for _, spec in items):
            raise ValueError("no such run")
        good = SimpleNamespace(outcome="good", finite=True, steps=1)
        return [
            SimpleNamespace(run_id=rid, spec=spec, solver=SOLVER, metrics=good,
                            trajectory=np.zeros((1, 1)), columns=("t",))
            for rid, spec in items
        ]  # fmt: skip


@pytest.fixture
def stand_in(monkeypatch: pytest.MonkeyPatch) -> _StandIn:
    simulator = _StandIn()
    monkeypatch.setattr(worker, "worker_simulator", lambda scenario, solver: simulator)
    return simulator


def test_a_task_of_another_run_stamp_is_failed_records_of_the_planned_ids(stand_in: _StandIn):
    mine = run_stamp(Scenario(), SOLVER)
    items = [("id-1", ELSEWHERE), ("id-2", RunSpec(0.4, 10.0, 10.0))]
    records = worker.simulate_batch(Scenario(), SOLVER, items, "key", stamp="another")
    one = worker.simulate_one(Scenario(), SOLVER, ELSEWHERE, "planned", "key", stamp="another")
    expected = f"run id mismatch: this worker's run stamp is {mine}, the plan's another"
    assert [(r.run_id, r.status, r.error) for r in [*records, one]] == [
        ("id-1", "failed", expected),
        ("id-2", "failed", expected),
        ("planned", "failed", expected),
    ]
    assert (one.spec, one.solver, one.metrics, one.trajectory) == (ELSEWHERE, SOLVER, None, None)
    assert stand_in.calls == []  # nothing simulated under ids the worker does not compute


def test_a_task_of_the_workers_stamp_runs_under_the_planned_ids(stand_in: _StandIn):
    stamp = run_stamp(Scenario(), SOLVER)
    items = [("id-1", ELSEWHERE), ("id-2", RunSpec(0.4, 10.0, 10.0))]
    records = worker.simulate_batch(Scenario(), SOLVER, items, "key", stamp=stamp)
    assert [(r.run_id, r.status) for r in records] == [("id-1", "good"), ("id-2", "good")]
    assert stand_in.calls == [["id-1", "id-2"]]  # one call: no run checked or identified again


def test_another_simulation_version_is_another_run_stamp(monkeypatch: pytest.MonkeyPatch):
    """What a worker of another ``SIMULATION_VERSION`` computes differs from this one's."""
    here = run_stamp(Scenario(), SOLVER)
    assert run_stamp(Scenario(), "clarabel") != here
    assert run_stamp(Scenario(kp=99.0), SOLVER) != here
    monkeypatch.setattr(run_spec, "SIMULATION_VERSION", run_spec.SIMULATION_VERSION + 1)
    run_stamp.cache_clear()
    try:
        assert run_stamp(Scenario(), SOLVER) != here
    finally:
        run_stamp.cache_clear()


def test_a_batch_that_raises_is_simulated_again_run_by_run(stand_in: _StandIn):
    items = [("id-raises", RAISES), ("id-elsewhere", ELSEWHERE)]
    records = worker.simulate_batch(Scenario(), SOLVER, items, "key")
    assert [(r.run_id, r.status, r.spec) for r in records] == [
        ("id-raises", "failed", RAISES),
        ("id-elsewhere", "good", ELSEWHERE),
    ]
    assert records[0].error is not None
    assert records[0].error.startswith("ValueError: no such run (at test_worker.py:")
    assert stand_in.calls == [["id-raises", "id-elsewhere"], ["id-raises"], ["id-elsewhere"]]
