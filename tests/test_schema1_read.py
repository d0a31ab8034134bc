"""`dataset` and `report` read a database of schema version 1 as it is, and change nothing.

The version-1 database is the smoke sweep copied into the version-1 tables (only the columns
version 1 had) with its trajectory folder: reading it must give what the current database
gives, except where version 1 has no column (the whole-arm metrics read as NULL).
"""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.results.store import Store

V1_SCHEMA = (Path(__file__).parent / "data" / "schema_v1.sql").read_text()

runner = CliRunner()


def as_version_1(current: Path, old: Path) -> None:
    """Copy the rows of ``current`` into a new version-1 database ``old`` (the columns that
    version 1 has), and its trajectory folder beside it."""
    connection = sqlite3.connect(old)
    try:
        connection.executescript(V1_SCHEMA)
        connection.execute("ATTACH DATABASE ? AS current", (str(current),))
        tables = connection.execute(
            "SELECT name FROM main.sqlite_master WHERE type = 'table' "
            "AND name NOT IN ('meta', 'sqlite_sequence')"
        ).fetchall()
        for (table,) in tables:
            columns = ", ".join(
                row[1] for row in connection.execute(f"PRAGMA main.table_info({table})")
            )
            connection.execute(
                f"INSERT INTO main.{table} ({columns}) SELECT {columns} FROM current.{table}"
            )
        connection.commit()
        connection.execute("DETACH DATABASE current")
    finally:
        connection.close()
    shutil.copytree(f"{current}-trajectories", f"{old}-trajectories")


@pytest.fixture(scope="module")
def databases(smoke_db: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the scored smoke sweep, its version-1 copy)."""
    folder = tmp_path_factory.mktemp("schema1")
    current, old = folder / "current.sqlite", folder / "old.sqlite"
    shutil.copy(smoke_db, current)
    shutil.copytree(f"{smoke_db}-trajectories", f"{current}-trajectories")
    scored = runner.invoke(app, ["score", "--db", str(current)])
    assert scored.exit_code == 0, scored.output
    as_version_1(current, old)
    with Store.open(old, read_only=True) as store:
        assert store.schema_version == "1"
        assert len(store.runs_frame()) == 18
    return current, old


def test_dataset_reads_a_version_1_database_as_it_is(
    databases: tuple[Path, Path], tmp_path: Path
) -> None:
    current, old_db = databases
    before = old_db.read_bytes()
    tables = {}
    for name, db in (("old", old_db), ("current", current)):
        out = tmp_path / f"{name}.csv"
        result = runner.invoke(app, ["dataset", "--db", str(db), "--out", str(out)])
        assert result.exit_code == 0, result.output
        tables[name] = pd.read_csv(out)
    assert len(tables["old"]) > 0
    pd.testing.assert_frame_equal(tables["old"], tables["current"])
    assert old_db.read_bytes() == before  # a reader changes nothing, not even the version


def test_report_reads_a_version_1_database_as_it_is(
    databases: tuple[Path, Path], tmp_path: Path
) -> None:
    old_db = databases[1]
    before = old_db.read_bytes()
    out = tmp_path / "report"
    result = runner.invoke(app, ["report", "--db", str(old_db), "--out", str(out)])
    assert result.exit_code == 0, result.output
    markdown = (out / "report.md").read_text()
    assert "Table 1" in markdown and (out / "index.html").is_file()
    assert old_db.read_bytes() == before
    with sqlite3.connect(old_db) as connection:
        (version,) = connection.execute(
            "SELECT value FROM meta WHERE key = 'schema_version'"
        ).fetchone()
    connection.close()
    assert version == "1"


def test_a_writer_reads_a_version_1_database_before_its_first_write_upgrades_it(
    databases: tuple[Path, Path], tmp_path: Path
) -> None:
    """A writer's reads before its first write (train --db reads the grid's gain range first)
    see the current columns, as a reader's do; the first write upgrades the file, and reads
    after it see the upgraded tables."""
    from cbfsweep.results.database import expected_schema_version
    from cbfsweep.results.score import judged_runs

    _, old_db = databases
    db = tmp_path / "writer.sqlite"
    shutil.copy(old_db, db)
    with Store.open(db, read_only=True) as reader:
        expected = judged_runs(reader)
    with Store.open(db) as store:
        assert store.schema_version == "1"
        pd.testing.assert_frame_equal(judged_runs(store), expected)
    with Store.open(db, read_only=True) as reader:
        assert reader.schema_version == "1"  # reading in a writer did not upgrade it
    with Store.open(db) as store:
        judged_runs(store)
        store.add_scenario(store.scenario(store.runs_frame()["scenario_hash"].iloc[0]))
        assert store.schema_version == expected_schema_version()
        pd.testing.assert_frame_equal(judged_runs(store), expected)
    with Store.open(db, read_only=True) as reader:
        assert reader.schema_version == expected_schema_version()
        assert len(reader.runs_frame()) == 18
