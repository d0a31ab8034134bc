"""Rerunning the same ``predict --refine`` reuses what the first one stored: no second sweep row."""

from __future__ import annotations

import hashlib
from pathlib import Path

from cbfsweep.core.config import Scenario
from cbfsweep.results.score import SEARCH_SWEEP_PREFIX
from cbfsweep.results.store import Store
from cbfsweep.search import Gains
from cbfsweep.search.refine import refine_in_store

SHORT = Scenario(t_end=1.5, t_move=1.2)


def _digest(db: Path) -> str:
    with Store.open(db, read_only=True) as store:
        tables = [
            store.query(f"SELECT * FROM {table} ORDER BY 1").to_csv()
            for table in ("sweeps", "sweep_runs", "runs")
        ]
    return hashlib.sha256("\n".join(tables).encode()).hexdigest()


def test_rerunning_the_same_refinement_adds_no_sweep_row(tmp_path: Path) -> None:
    db = tmp_path / "r.sqlite"
    answers, digests = [], []
    for _ in range(3):
        with Store.create_or_open(db) as store:
            answers.append(refine_in_store(store, SHORT, "closed-form", 0.25, Gains(15.0, 5.0), 4))
        digests.append(_digest(db))
        with Store.open(db, read_only=True) as store:
            sweeps = store.sweeps_frame()
        assert list(sweeps["grid_name"]) == [f"{SEARCH_SWEEP_PREFIX}refine"]
        assert sweeps["finished_at"].notna().all()
    first, *again = answers
    assert first.result.new_runs == first.result.simulations > 0
    for rerun in again:
        assert rerun.result.new_runs == 0
        assert rerun.result.best == first.result.best and rerun.best_row == first.best_row
    assert digests[0] == digests[1] == digests[2]  # nothing written by a rerun
    with Store.create_or_open(db) as store:  # another budget is another refinement
        refine_in_store(store, SHORT, "closed-form", 0.25, Gains(15.0, 5.0), 2)
        assert len(store.sweeps_frame()) == 1  # its runs are all stored: still one row
