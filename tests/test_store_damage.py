"""Stored data that was damaged, lost or reached by another name: refused in one line, never
made worse (readers on a damaged file, a creation on a full disk, a database behind a link)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from model_db import FakeRun, build_db
from typer.testing import CliRunner

from cbfsweep.cli import app


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A database of 150 runs (10 pages or more, so a third of it cuts tables short)."""
    path = tmp_path_factory.mktemp("built") / "d.sqlite"
    return build_db(
        path, [FakeRun(0.2, float(k1), float(k2)) for k1 in range(1, 16) for k2 in range(1, 11)]
    )


def _database(built: Path, path: Path) -> Path:
    shutil.copy(built, path)
    return path


# --- readers on a damaged database --------------------------------------------------------------


def _random_bytes(db: Path) -> None:
    db.write_bytes(os.urandom(64 * 1024))


def _truncated(db: Path) -> None:
    data = db.read_bytes()
    db.write_bytes(data[: len(data) // 3])


def _header_then_noise(db: Path) -> None:
    data = db.read_bytes()
    db.write_bytes(data[:100] + os.urandom(len(data) - 100))


def _bad_page_size(db: Path) -> None:  # SQLite: "file is not a database"
    data = bytearray(db.read_bytes())
    data[16:18] = b"\x00\x03"
    db.write_bytes(bytes(data))


READERS = {
    "runs": lambda db, out: ["runs", "--db", str(db)],
    "runs --json": lambda db, out: ["runs", "--db", str(db), "--json"],
    "scenarios": lambda db, out: ["scenarios", "--db", str(db)],
    "report": lambda db, out: ["report", "--db", str(db), "--out", str(out)],
    "export": lambda db, out: ["export", "--db", str(db), "--out", str(out / "runs.csv")],
}


@pytest.mark.parametrize("reader", list(READERS))
@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        (_random_bytes, "not an SQLite database"),
        (_truncated, "the database file is damaged"),
        (_header_then_noise, "the database file is damaged"),
        (_bad_page_size, "the database file is damaged"),
    ],
)
def test_a_reader_on_a_damaged_database_says_so_in_one_line(
    built: Path, tmp_path: Path, reader: str, damage, reason: str
):
    db = _database(built, tmp_path / "d.sqlite")
    damage(db)
    before = db.read_bytes()
    out = tmp_path / "out"
    result = CliRunner().invoke(app, READERS[reader](db, out))
    assert result.exit_code == 2, (result.output, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cbfsweep: error: "), result.stderr
    assert str(db) in lines[0] and reason in lines[0]
    assert db.read_bytes() == before
    assert not out.exists() or not any(out.iterdir())
