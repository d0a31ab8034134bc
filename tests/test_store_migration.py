"""A database of schema version 1 (before the whole-arm metrics) is read as it is and upgraded
in place when opened for writing, keeping every row."""

from __future__ import annotations

import math
import shutil
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import Scenario
from cbfsweep.results.records import ARM_METRIC_COLUMNS, RUN_COLUMNS
from cbfsweep.results.store import Store, expected_schema_version

V1_SCHEMA = (Path(__file__).parent / "data" / "schema_v1.sql").read_text()


def _version_1_database(path: Path) -> None:
    """A version-1 database with one scenario, sweep and good run (no trajectory needed)."""
    with sqlite3.connect(path) as connection:
        connection.executescript(V1_SCHEMA)
        connection.execute("INSERT INTO scenarios VALUES ('abc', '{}')")
        connection.execute(
            "INSERT INTO sweeps (grid_name, grid_json, scenario_hash, scenario_json, solver, "
            "packages_json, machine, backend, jobs, n_runs, started_at) "
            "VALUES ('g', '{}', 'abc', '{}', 'closed-form', '{}', '{}', 'loky', 1, 1, 'now')"
        )
        connection.execute(
            "INSERT INTO runs (run_id, sweep_id, scenario_hash, solver, r_o, k1, k2, status, "
            "min_clearance, good_run, ctrl_effort, track_sep, created_at) "
            "VALUES ('r1', 1, 'abc', 'closed-form', 0.2, 10, 10, 'failed', 0.1, 0, 1.0, 2.0, 'x')"
        )
    connection.close()


def test_version_1_is_read_as_it_is(tmp_path: Path):
    db = tmp_path / "old.sqlite"
    _version_1_database(db)
    before = db.read_bytes()
    with Store.open(db, read_only=True) as store:
        runs = store.runs_frame()
    assert list(runs.columns) == list(RUN_COLUMNS)
    assert runs.loc[0, "run_id"] == "r1" and runs.loc[0, "min_clearance"] == 0.1
    assert math.isnan(runs.loc[0, "min_clearance_arm"])
    assert db.read_bytes() == before  # a reader changes nothing


def test_version_1_is_upgraded_by_the_first_write(tmp_path: Path):
    db = tmp_path / "old.sqlite"
    _version_1_database(db)
    with Store.open(db) as store:
        assert store.runs_frame().loc[0, "ctrl_effort"] == 1.0
        store.add_scenario(Scenario())
        assert store.runs_frame().loc[0, "ctrl_effort"] == 1.0
    with sqlite3.connect(db) as connection:
        (version,) = connection.execute(
            "SELECT value FROM meta WHERE key = 'schema_version'"
        ).fetchone()
        columns = [row[1] for row in connection.execute("PRAGMA table_info(runs)")]
    connection.close()
    assert version == expected_schema_version() == "5"
    assert columns == list(RUN_COLUMNS) and set(ARM_METRIC_COLUMNS) <= set(columns)


def test_a_newer_version_is_refused(tmp_path: Path):
    db = tmp_path / "new.sqlite"
    _version_1_database(db)
    with sqlite3.connect(db) as connection:
        connection.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    connection.close()
    copy = tmp_path / "copy.sqlite"
    shutil.copy(db, copy)
    with pytest.raises(Exception, match="schema version 99"):
        Store.open(db)
    assert db.read_bytes() == copy.read_bytes()


def _schema_version(db: Path) -> str:
    with sqlite3.connect(db) as connection:
        (version,) = connection.execute(
            "SELECT value FROM meta WHERE key = 'schema_version'"
        ).fetchone()
    connection.close()
    return str(version)


def test_a_writer_refused_before_it_writes_leaves_an_older_database_as_it_was(tmp_path: Path):
    db = tmp_path / "old.sqlite"
    _version_1_database(db)
    with sqlite3.connect(db) as connection:
        connection.execute("DELETE FROM runs")  # score refuses a database without runs
    connection.close()
    connection = sqlite3.connect(db, isolation_level=None)
    assert connection.execute("PRAGMA journal_mode = WAL").fetchone() == ("wal",)  # as made
    connection.close()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    result = CliRunner().invoke(app, ["score", "--db", str(db)])
    assert result.exit_code == 2 and "no runs to score" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.suffix != ".lock"}
    assert after == before and _schema_version(db) == "1"
    with Store.open(db) as store:  # opened for writing, nothing written: still version 1
        assert store.schema_version == "1" and len(store.runs_frame()) == 0
    assert _schema_version(db) == "1" and db.read_bytes() == before[db.name]
    with Store.open(db) as store:  # the first write upgrades it
        store.add_scenario(Scenario())
        assert store.schema_version == expected_schema_version()
    assert _schema_version(db) == expected_schema_version()
