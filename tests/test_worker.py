"""The worker side of a sweep (``pipeline/worker.py``): what a task returns for each run.

The simulator is a stand-in, so that only the task's own rules are under test: a run that
raises, and a run simulated under another run id than the parent planned (a worker of another
cbfsweep or ``SIMULATION_VERSION``), each become a ``failed`` record of the planned id, and a
batch that raises is simulated again run by run.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.pipeline import worker

RAISES = RunSpec(0.2, 10.0, 10.0)
ELSEWHERE = RunSpec(0.3, 10.0, 10.0)


class _StandIn:
    """Runs ``RAISES`` raise; every other run comes back under the run id ``another``."""

    def run(self, spec: RunSpec) -> SimpleNamespace:
        if spec == RAISES:
            raise ValueError("no such run")
        return SimpleNamespace(run_id="another", spec=spec)

    def run_batch(self, specs: list[RunSpec]) -> list[SimpleNamespace]:
        return [self.run(spec) for spec in specs]


@pytest.fixture
def stand_in(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(worker, "worker_simulator", lambda scenario, solver: _StandIn())


@pytest.mark.usefixtures("stand_in")
def test_a_run_under_another_run_id_is_a_failed_record_of_the_planned_id():
    record = worker.simulate_one(Scenario(), "closed-form", ELSEWHERE, "planned", "key")
    assert (record.run_id, record.status, record.spec, record.solver) == (
        "planned",
        "failed",
        ELSEWHERE,
        "closed-form",
    )
    assert record.error == "run id mismatch: simulated another"
    assert record.metrics is None and record.trajectory is None


@pytest.mark.usefixtures("stand_in")
def test_a_batch_that_raises_is_simulated_again_run_by_run():
    items = [("id-raises", RAISES), ("id-elsewhere", ELSEWHERE)]
    records = worker.simulate_batch(Scenario(), "closed-form", items, "key")
    assert [(r.run_id, r.status, r.spec) for r in records] == [
        ("id-raises", "failed", RAISES),
        ("id-elsewhere", "failed", ELSEWHERE),
    ]
    assert records[0].error is not None
    assert records[0].error.startswith("ValueError: no such run (at test_worker.py:")
    assert records[1].error == "run id mismatch: simulated another"


@pytest.mark.usefixtures("stand_in")
def test_a_batch_under_another_run_id_is_failed_records():
    items = [("id-1", ELSEWHERE), ("id-2", RunSpec(0.4, 10.0, 10.0))]
    records = worker.simulate_batch(Scenario(), "closed-form", items, "key")
    assert [(r.run_id, r.status, r.error) for r in records] == [
        ("id-1", "failed", "run id mismatch: simulated another"),
        ("id-2", "failed", "run id mismatch: simulated another"),
    ]
