"""The results store: schema, round trips, invariants, and refusing foreign files unchanged."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import sqlite3
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cbfsweep.core.config import RunSpec, Scenario, scenario_hash
from cbfsweep.core.metrics import TRAJECTORY_COLUMNS, Metrics
from cbfsweep.exceptions import StoreError
from cbfsweep.results.records import SweepProvenance
from cbfsweep.results.store import (
    METRIC_COLUMNS,
    RUN_COLUMNS,
    RunRecord,
    Store,
    expected_schema_version,
    trajectory_dir,
)

SCENARIO = Scenario(t_end=3.0, t_move=2.5)
KEY = scenario_hash(SCENARIO)


def metrics(**changes: object) -> Metrics:
    values: dict[str, object] = {
        "min_clearance": 0.15,
        "collided": False,
        "min_h": 0.02,
        "end_error": 0.001,
        "reached": True,
        "finite": True,
        "good_run": True,
        "ctrl_effort": 600.0,
        "ctrl_effort_dyn": 120.0,
        "track_sep": 0.3,
        "qp_active_fraction": 0.25,
        "qp_failures": 0,
        "qp_first_failure_t": math.nan,
        "max_velocity_ratio": 1.5,
        "max_effort_ratio": 0.4,
        "steps": 3000,
        "wall_time_s": 0.1,
    }
    values.update(changes)
    return Metrics(**values)  # type: ignore[arg-type]


def record(k1: float, status: str = "good", rng: np.random.Generator | None = None) -> RunRecord:
    spec = RunSpec(0.2, k1, 10.0)
    run_id = hashlib.sha256(repr(k1).encode()).hexdigest()[:24]
    if status == "failed":
        return RunRecord.failed(run_id, KEY, "closed-form", spec, "RuntimeError: boom")
    rng = rng or np.random.default_rng(int(k1))
    trajectory = rng.normal(size=(300, len(TRAJECTORY_COLUMNS)))
    trajectory[:, 0] = np.arange(300) * 0.01
    m = (
        metrics(end_error=math.inf, finite=False, good_run=False)
        if status == "diverged"
        else metrics()
    )
    return RunRecord(run_id, KEY, "closed-form", spec, status, None, m, trajectory)


@pytest.fixture()
def store(tmp_path: Path):
    with Store.create_or_open(tmp_path / "r" / "db.sqlite") as s:
        s.add_scenario(SCENARIO)
        yield s


def sweep(store: Store) -> int:
    return store.begin_sweep(
        grid_name="test",
        grid_json="{}",
        scenario=SCENARIO,
        solver="closed-form",
        n_runs=3,
        provenance=SweepProvenance(packages={"numpy": np.__version__}, machine={"cpus": 2}),
    )


def test_new_database_has_the_schema_meta_and_wal(store: Store):
    meta = dict(store.connection.execute("SELECT key, value FROM meta").fetchall())
    assert meta == {
        "application_id": "cbfsweep",
        "schema_version": expected_schema_version(),
        "trajectory_dir": "{name}-trajectories",
    }
    assert store.trajectory_dir == store.path.with_name("db.sqlite-trajectories")
    assert store.connection.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    tables = {r[0] for r in store.connection.execute("SELECT name FROM sqlite_master")}
    assert {"meta", "scenarios", "sweeps", "runs", "sweep_runs", "scores"} <= tables


def test_runs_table_has_a_column_for_every_metric(store: Store):
    columns = [r[1] for r in store.connection.execute("PRAGMA table_info(runs)")]
    assert tuple(columns) == RUN_COLUMNS
    assert set(METRIC_COLUMNS) == {f.name for f in dataclasses.fields(Metrics)}
    scores = {r[1]: r for r in store.connection.execute("PRAGMA table_info(scores)")}
    assert list(scores) == [
        "run_id",
        "score",
        "effort",
        "normalise",
        "scored_at",
        "safety",
        "margin",
    ]
    assert scores["run_id"][5] == 1  # primary key


def test_write_and_read_back_rows_and_trajectories(store: Store):
    sweep_id = sweep(store)
    batch = [record(1.0), record(2.0, "diverged"), record(3.0, "failed")]
    assert store.write_results(batch, sweep_id) == 3
    frame = store.runs_frame().set_index("run_id")
    good, diverged, failed = (frame.loc[r.run_id] for r in batch)
    assert good["status"] == "good" and bool(good["good_run"]) and not good["collided"]
    assert good["ctrl_effort"] == 600.0 and math.isnan(good["qp_first_failure_t"])
    assert diverged["end_error"] == math.inf and not diverged["finite"]
    assert failed["status"] == "failed" and failed["error"] == "RuntimeError: boom"
    assert pd.isna(failed["collided"]) and not failed["good_run"] and pd.isna(failed["steps"])
    assert frame["good_run"].dtype == bool and frame["steps"].dtype == "Int64"
    # every non-failed row has its trajectory; float32 storage keeps ~7 digits
    for r in batch[:2]:
        stored = store.trajectory(r.run_id)
        assert list(stored.columns) == list(TRAJECTORY_COLUMNS)
        assert r.trajectory is not None
        np.testing.assert_allclose(stored.to_numpy(), r.trajectory, rtol=1e-6, atol=1e-6)
    with pytest.raises(StoreError, match=r"failed .* no trajectory"):
        store.trajectory(batch[2].run_id)
    with pytest.raises(StoreError, match="no run with id"):
        store.trajectory("nope")
    leftovers = [p.name for p in store.trajectory_dir.iterdir() if not p.name.endswith(".parquet")]
    assert leftovers == [] and len(list(store.trajectory_dir.glob(".*"))) == 0


def test_a_run_is_stored_once_and_never_changed_except_a_failed_one(store: Store):
    sweep_id = sweep(store)
    first = record(1.0)
    store.write_results([first], sweep_id)
    before = store.runs_frame()
    changed = dataclasses.replace(first, metrics=metrics(ctrl_effort=1.0))
    assert store.write_results([changed], sweep_id) == 0
    pd.testing.assert_frame_equal(store.runs_frame(), before)
    failed = record(5.0, "failed")
    store.write_results([failed], sweep_id)
    assert store.existing_run_ids([failed.run_id]) == {failed.run_id}
    assert store.existing_run_ids([failed.run_id], include_failed=False) == set()
    retried = dataclasses.replace(record(5.0), run_id=failed.run_id)
    assert store.write_results([retried], sweep_id) == 1
    assert store.runs_by_id([failed.run_id])[failed.run_id]["status"] == "good"
    assert len(store.runs_frame()) == 2


def test_filters_chunked_lookups_and_named_queries(store: Store):
    sweep_id = sweep(store)
    batch = [record(float(k)) for k in range(1, 8)] + [record(9.0, "failed")]
    store.write_results(batch, sweep_id)
    assert len(store.runs_frame(status="failed")) == 1
    assert len(store.runs_frame(r_o=0.2)) == 8 and len(store.runs_frame(r_o=0.3)) == 0
    assert len(store.runs_frame(sweep_id=sweep_id)) == 8
    ids = [r.run_id for r in batch] + [f"missing{i}" for i in range(1200)]
    assert store.existing_run_ids(ids) == {r.run_id for r in batch}
    assert set(store.runs_by_id(ids)) == {r.run_id for r in batch}
    counts = store.query("outcome_counts")
    assert counts.loc[0, "good"] == 7 and counts.loc[0, "failed"] == 1
    assert store.query("SELECT count(*) AS n FROM runs WHERE k1 > ?", (3,)).loc[0, "n"] == 5
    with pytest.raises(StoreError, match=r"no named query 'nope'; available: .*runs"):
        store.query("nope")
    with pytest.raises(StoreError, match="status must be one of"):
        store.runs_frame(status="great")
    sweeps = store.sweeps_frame()
    assert sweeps.loc[0, "n_stored"] == 8 and sweeps.loc[0, "n_simulated"] == 8


def test_scenario_round_trips(store: Store):
    assert store.scenario(KEY) == SCENARIO
    with pytest.raises(StoreError, match="no scenario"):
        store.scenario("0" * 16)


def test_unfinished_sweep_is_resumed_finished_one_is_not(store: Store):
    first = sweep(store)
    assert sweep(store) == first
    store.finish_sweep(first)
    assert sweep(store) == first + 1


def test_export_runs_and_trajectory(store: Store, tmp_path: Path):
    sweep_id = sweep(store)
    store.write_results([record(1.0), record(2.0)], sweep_id)
    assert store.export_runs(tmp_path / "runs.csv") == 2
    assert store.export_runs(tmp_path / "runs.parquet", status="good") == 2
    csv = pd.read_csv(tmp_path / "runs.csv")
    assert list(csv.columns) == list(RUN_COLUMNS)
    parquet = pd.read_parquet(tmp_path / "runs.parquet")
    assert sorted(parquet["run_id"]) == sorted(csv["run_id"])
    run = record(1.0).run_id
    assert store.export_trajectory(run, tmp_path / "traj.csv") == 300
    assert list(pd.read_csv(tmp_path / "traj.csv").columns) == list(TRAJECTORY_COLUMNS)
    with pytest.raises(StoreError, match="unknown export format"):
        store.export_runs(tmp_path / "runs.xlsx")


def test_parquet_folder_is_beside_the_database(tmp_path: Path):
    assert trajectory_dir("results/paper.sqlite") == Path("results/paper.sqlite-trajectories")
    db = tmp_path / "paper.sqlite"
    Store.create_or_open(db).close()
    assert trajectory_dir(db) == tmp_path / "paper.sqlite-trajectories"


def test_open_refuses_a_missing_file_and_does_not_create_it(tmp_path: Path):
    with pytest.raises(StoreError, match="no such database"):
        Store.open(tmp_path / "missing.sqlite")
    assert not (tmp_path / "missing.sqlite").exists()


def _foreign_files(tmp_path: Path) -> dict[str, Path]:
    text = tmp_path / "notes.sqlite"
    text.write_text("hello, not a database\n" * 10)
    empty = tmp_path / "empty.sqlite"
    empty.touch()
    other = tmp_path / "other.sqlite"
    with sqlite3.connect(other) as c:
        c.execute("CREATE TABLE things (x)")
        c.execute("INSERT INTO things VALUES (1)")
    c.close()
    alien = tmp_path / "alien.sqlite"
    with sqlite3.connect(alien) as c:
        c.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)")
        c.execute("INSERT INTO meta VALUES ('application_id', 'someone-else')")
    c.close()
    future = tmp_path / "future.sqlite"
    with Store.create_or_open(future) as s:
        s.connection.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    return {
        "not an SQLite database": text,
        "not an SQLite database ": empty,
        "not a cbfsweep results database": other,
        "not a cbfsweep results database ": alien,
        "schema version 99": future,
    }


@pytest.mark.parametrize("opener", [Store.open, Store.create_or_open])
def test_foreign_or_other_version_files_are_refused_unchanged(tmp_path: Path, opener):
    for message, path in _foreign_files(tmp_path).items():
        before = path.read_bytes()
        with pytest.raises(StoreError, match=message.strip()):
            opener(path)
        assert path.read_bytes() == before, path
        assert not trajectory_dir(path).exists()
