"""The store under hostile input (issue 9): any file name, nothing touched by a refusal."""

from __future__ import annotations

import dataclasses
import gc
import hashlib
import math
import os
import re
import shutil
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from model_db import FakeRun, build_db
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario, run_id, scenario_hash
from cbfsweep.core.metrics import TRAJECTORY_COLUMNS, Metrics
from cbfsweep.exceptions import StoreError
from cbfsweep.pipeline.grids import Grid
from cbfsweep.pipeline.sweep import Execution, run_sweep
from cbfsweep.results.records import SweepProvenance
from cbfsweep.results.store import (
    RESERVED_SUFFIXES,
    RunRecord,
    Store,
    lock_path,
    trajectory_dir,
    transaction,
)
from cbfsweep.results.trajectories import footer_names

SCENARIO = Scenario(t_end=3.0, t_move=2.5)
METRICS = Metrics(
    min_clearance=0.05,
    collided=False,
    min_h=0.01,
    end_error=0.0,
    reached=True,
    finite=True,
    good_run=True,
    ctrl_effort=1800.0,
    ctrl_effort_dyn=50.0,
    track_sep=0.5,
    qp_active_fraction=0.1,
    qp_failures=0,
    qp_first_failure_t=math.nan,
    max_velocity_ratio=1.0,
    max_effort_ratio=0.4,
    steps=12000,
    wall_time_s=0.5,
)


def checksums(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder`` (recursively), by relative path."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _usable(name: str) -> bool:
    raw = os.fsencode(name)
    return (
        name not in (".", "..") and len(raw) <= 150 and not name.lower().endswith(RESERVED_SUFFIXES)
    )


# Any name a Linux filesystem allows: every character but "/" and NUL (no lone surrogates,
# which have no UTF-8 bytes), at most 150 bytes so the sidecar names fit in NAME_MAX.
FILE_NAMES = st.text(
    st.characters(blacklist_categories=("Cs",), blacklist_characters="/\x00"),
    min_size=1,
    max_size=40,
).filter(_usable)


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(first=FILE_NAMES, second=FILE_NAMES)
@example(first="cA.sqlite", second="c%41.sqlite")
@example(first="a", second="a#b.sqlite")
@example(first="x.sqlite", second="x.sqlite?mode=ro")
@example(first="b%2Fc", second="b c")
@example(first="file:a", second="a")
def test_two_file_names_never_touch_each_others_database(first: str, second: str):
    if first == second:
        return
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        with Store.create_or_open(root / first) as store:
            store.add_scenario(SCENARIO)
        before = checksums(root)
        with Store.create_or_open(root / second) as store:
            assert store.path == root / second
            store.add_scenario(Scenario())
        after = checksums(root)
        # the first database's files are as they were; the second one exists and holds its row
        assert {k: v for k, v in after.items() if k in before} == before
        assert second in after
        with Store.open(root / second) as store:
            assert len(store.query("SELECT * FROM scenarios")) == 1
        with Store.open(root / first) as store:
            assert len(store.query("SELECT * FROM scenarios")) == 1


@pytest.mark.parametrize("suffix", ["-wal", "-shm", "-journal"])
def test_a_name_sqlite_uses_for_its_own_files_is_refused(tmp_path: Path, suffix: str):
    with Store.create_or_open(tmp_path / "x") as store:
        store.add_scenario(SCENARIO)
    before = checksums(tmp_path)
    with pytest.raises(StoreError, match=f"must not end with {suffix!r}"):
        Store.create_or_open(tmp_path / f"x{suffix}")
    assert checksums(tmp_path) == before


def _dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait(timeout=60)
    return child.pid


def test_temporaries_of_a_creation_killed_midway_are_removed(tmp_path: Path):
    # what kill -9 during Store.create_or_open leaves: the temporary database and its WAL
    dead = _dead_pid()
    stale = [tmp_path / f".x.sqlite.creating-{dead}", tmp_path / f".x.sqlite.creating-{dead}-wal"]
    for path in stale:
        path.write_bytes(b"half a database")
    alive = tmp_path / f".x.sqlite.creating-{os.getppid()}"  # another process, still creating
    other = tmp_path / f".y.sqlite.creating-{dead}"  # another database's: not ours to judge
    for path in (alive, other):
        path.write_bytes(b"in progress")
    with Store.create_or_open(tmp_path / "x.sqlite") as store:
        store.add_scenario(SCENARIO)
    assert not any(p.exists() for p in stale)
    assert alive.exists() and other.exists()
    names = sorted(p.name for p in tmp_path.iterdir())
    assert ".x.sqlite.creating-" not in " ".join(n for n in names if n != alive.name)
    with pytest.raises(StoreError, match="must not look like the temporary file"):
        Store.create_or_open(tmp_path / f".z.creating-{dead}")


# --- transactions and damaged files -----------------------------------------------------------


def _database(path: Path, n: int = 120) -> Path:
    gains = [(float(k1), float(k2)) for k1 in range(1, n // 10 + 1) for k2 in range(1, 11)]
    return build_db(path, [FakeRun(0.2, k1, k2) for k1, k2 in gains])


def _records(n: int, start: int = 1000) -> list[RunRecord]:
    key = scenario_hash(Scenario())
    trajectory = np.zeros((2, len(TRAJECTORY_COLUMNS)))
    out = []
    for i in range(start, start + n):
        spec = RunSpec(0.3, float(i), 1.0)
        rid = run_id(Scenario(), spec, "closed-form")
        out.append(RunRecord(rid, key, "closed-form", spec, "good", None, METRICS, trajectory))
    return out


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
def test_a_full_disk_during_a_write_reports_the_full_disk(tmp_path: Path):
    db = _database(tmp_path / "full.sqlite")
    with Store.open(db) as store:
        sweep_id = int(store.sweeps_frame().loc[0, "id"])
        before = store.runs_frame()
        (pages,) = store.connection.execute("PRAGMA page_count").fetchone()
        store.connection.execute(f"PRAGMA max_page_count = {pages}")  # no room to grow
        with pytest.raises(StoreError) as caught:
            store.write_results(_records(200), sweep_id)
        message = str(caught.value)
        assert "the disk is full" in message and "database or disk is full" in message
        assert "no transaction is active" not in message
        assert not store.connection.in_transaction
        pd.testing.assert_frame_equal(store.runs_frame(), before)


class _FailingCommit:
    """A connection whose COMMIT fails with an I/O error and whose ROLLBACK fails too."""

    def __init__(self, connection: sqlite3.Connection) -> None:
        self._connection = connection

    @property
    def in_transaction(self) -> bool:
        return self._connection.in_transaction

    def execute(self, sql: str, *args: object) -> sqlite3.Cursor:
        if sql in ("COMMIT", "ROLLBACK"):
            if sql == "ROLLBACK":
                self._connection.execute("ROLLBACK")
            error = sqlite3.OperationalError("disk I/O error" if sql == "COMMIT" else "busy")
            error.sqlite_errorname = "SQLITE_IOERR"  # type: ignore[attr-defined]
            raise error
        return self._connection.execute(sql, *args)


def test_a_failed_rollback_never_hides_the_error_that_caused_it(tmp_path: Path):
    db = _database(tmp_path / "io.sqlite")
    with Store.open(db) as store:
        failing = _FailingCommit(store.connection)
        with (
            pytest.raises(StoreError, match=r"input/output error .*disk I/O error"),
            transaction(failing, "writing failed"),  # type: ignore[arg-type]
        ):
            store.connection.execute("DELETE FROM scores")
        assert not store.connection.in_transaction
        with pytest.raises(KeyError), transaction(failing, "x"):  # type: ignore[arg-type]
            raise KeyError("the body's own error stays itself")


def _drop_runs(db: Path) -> None:
    with sqlite3.connect(db) as connection:
        connection.execute("DROP TABLE runs")
    connection.close()


def _overwrite_a_page(db: Path) -> None:
    """Write garbage over the header of the runs_by_gains index's root page."""
    with sqlite3.connect(db) as connection:
        (page_size,) = connection.execute("PRAGMA page_size").fetchone()
        (root,) = connection.execute(
            "SELECT rootpage FROM sqlite_master WHERE name = 'runs_by_gains'"
        ).fetchone()
    connection.close()
    with db.open("r+b") as handle:
        handle.seek((root - 1) * page_size)
        handle.write(b"\x07\xff\xff\xff\xff\xff\xff\xff")


@pytest.mark.parametrize("opener", [Store.open, Store.create_or_open])
@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (_drop_runs, "missing from the schema: runs, runs_by_gains"),
        (_overwrite_a_page, "quick_check|SQLite: database disk image is malformed"),
    ],
)
def test_a_damaged_database_is_refused_with_the_reason_and_left_unchanged(
    tmp_path: Path, opener, damage, message: str
):
    db = _database(tmp_path / "damaged.sqlite")
    damage(db)
    before = checksums(tmp_path)
    with pytest.raises(StoreError) as caught:
        opener(db)
    assert "the database file is damaged" in str(caught.value) and str(db) in str(caught.value)
    assert re.search(message, str(caught.value)), caught.value
    assert checksums(tmp_path) == before


# --- one writer, any readers, read-only databases ---------------------------------------------

_HOLDER = """
import sys
from cbfsweep.results.store import Store
store = Store.open(sys.argv[1])
print("holding", flush=True)
sys.stdin.readline()
"""


@pytest.fixture()
def holder(tmp_path: Path):
    """A database and a second process that holds it open for writing until killed."""
    db = _database(tmp_path / "held.sqlite")
    child = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(db)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "holding"  # bounded: the child exits on error
        yield db, child
    finally:
        child.kill()
        child.wait(timeout=60)


def test_a_second_writer_is_refused_with_the_holders_pid_and_readers_still_read(holder):
    db, child = holder
    before = checksums(db.parent)
    for opener in (Store.open, Store.create_or_open):
        with pytest.raises(StoreError) as caught:
            opener(db)
        message = str(caught.value)
        assert f"pid {child.pid}" in message and "another process is writing" in message
        assert "\n" not in message
    with Store.open(db, read_only=True) as reader:
        assert len(reader.runs_frame()) == 120
    result = CliRunner().invoke(app, ["run", "--grid", "smoke", "--db", str(db)])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert (
        len(lines) == 1 and lines[0].startswith("cbfsweep: error:") and str(child.pid) in lines[0]
    )
    assert checksums(db.parent) == before


def test_the_lock_goes_with_the_process_that_held_it(holder):
    db, child = holder
    child.kill()  # kill -9: no clean-up code runs, the kernel releases the flock
    child.wait(timeout=60)
    with Store.open(db) as store:
        store.add_scenario(SCENARIO)
        assert lock_path(db).read_text().split("\n")[0] == str(os.getpid())
        with pytest.raises(StoreError, match=f"pid {os.getpid()}"):
            Store.open(db)  # a second writer in this same process is refused too
    with Store.open(db) as store:  # closed: free again
        pass


def test_a_read_only_store_refuses_to_write(tmp_path: Path):
    db = _database(tmp_path / "ro.sqlite")
    before = checksums(tmp_path)
    with Store.open(db, read_only=True) as store:
        with pytest.raises(StoreError, match="opened read-only"):
            store.add_scenario(SCENARIO)
        with pytest.raises(StoreError, match="opened read-only"):
            store.write_results(_records(1), 1)
    assert checksums(tmp_path) == before  # the lock file too: a reader never writes it


def _chattr(flag: str, *paths: Path) -> bool:
    result = subprocess.run(["chattr", flag, *map(str, paths)], capture_output=True, check=False)
    return result.returncode == 0


@pytest.fixture()
def immutable(tmp_path: Path):
    """``mark(*paths)`` makes files/folders immutable (as a read-only mount: even root cannot
    write); undone after the test. Skips where ``chattr +i`` is not allowed."""
    if shutil.which("chattr") is None:
        pytest.skip("needs chattr")
    marked: list[Path] = []

    def mark(*paths: Path) -> None:
        if not _chattr("+i", *paths):
            pytest.skip("chattr +i not permitted here")
        marked.extend(paths)

    yield mark
    if marked:
        _chattr("-i", *marked)


def test_a_database_in_a_read_only_folder_is_read_and_never_called_foreign(
    tmp_path: Path, immutable
):
    folder = tmp_path / "mount"
    db = _database(folder / "paper.sqlite")
    before = checksums(folder)
    immutable(db, folder)
    with Store.open(db, read_only=True) as store:
        assert len(store.runs_frame()) == 120
    result = CliRunner().invoke(app, ["runs", "--db", str(db), "--json"])
    assert result.exit_code == 0, result.output
    for opener in (Store.open, Store.create_or_open):
        with pytest.raises(StoreError, match="is read-only") as caught:
            opener(db)
        assert "not a cbfsweep" not in str(caught.value)
    assert checksums(folder) == before


def test_a_read_only_database_file_refuses_a_writer_plainly(tmp_path: Path, immutable):
    db = _database(tmp_path / "paper.sqlite")
    before = checksums(tmp_path)
    immutable(db)
    with pytest.raises(StoreError, match="the database file is read-only") as caught:
        Store.open(db)
    assert "not a cbfsweep" not in str(caught.value)
    with Store.open(db, read_only=True) as store:
        assert len(store.runs_frame()) == 120
    assert checksums(tmp_path)[db.name] == before[db.name]


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores file permissions")
def test_chmod_read_only_database(tmp_path: Path):
    folder = tmp_path / "ro"
    db = _database(folder / "paper.sqlite")
    db.chmod(0o444)
    folder.chmod(0o555)
    try:
        with Store.open(db, read_only=True) as store:
            assert len(store.runs_frame()) == 120
        with pytest.raises(StoreError, match="is read-only"):
            Store.open(db)
    finally:
        folder.chmod(0o755)


def test_changes_only_in_the_wal_of_a_read_only_folder_are_refused_not_hidden(
    tmp_path: Path, immutable
):
    db = _database(tmp_path / "live" / "paper.sqlite")
    copy = tmp_path / "snapshot"
    copy.mkdir()
    writer = sqlite3.connect(db, isolation_level=None)
    try:  # a snapshot taken while a writer had committed to the WAL only
        writer.execute("DELETE FROM scores")
        writer.execute("INSERT INTO meta (key, value) VALUES ('note', 'in the WAL only')")
        shutil.copy(db, copy / db.name)
        shutil.copy(f"{db}-wal", copy / f"{db.name}-wal")
    finally:
        writer.close()
    assert (copy / f"{db.name}-wal").stat().st_size > 0
    immutable(copy / db.name, copy / f"{db.name}-wal", copy)
    with pytest.raises(StoreError, match="holds changes not yet in the database file"):
        Store.open(copy / db.name, read_only=True)


# --- the trajectory folder ----------------------------------------------------------------------


def _write_one(db: Path) -> Path:
    """Create ``db`` (or open it), store one run; the folder its trajectory went to."""
    with Store.create_or_open(db) as store:
        sweep_id = store.begin_sweep(
            grid_name="t",
            grid_json="{}",
            scenario=Scenario(),
            solver="closed-form",
            n_runs=1,
            provenance=SweepProvenance(),
        )
        record = _records(1)[0]
        store.write_results([record], sweep_id)
        assert store.trajectory_path(record.run_id).is_file()
        return store.trajectory_dir


def test_two_databases_never_share_a_trajectory_folder(tmp_path: Path):
    names = ["x.sqlite", "x.db", "x", "x.parquet", "x.sqlite.bak"]
    folders = {name: _write_one(tmp_path / name) for name in names}
    assert len(set(folders.values())) == len(names)
    for name, folder in folders.items():
        assert folder == tmp_path / f"{name}-trajectories" == trajectory_dir(tmp_path / name)
        assert folder != tmp_path / name and (tmp_path / name).is_file()
        with Store.open(tmp_path / name, read_only=True) as store:
            assert len(store.runs_frame()) == 1 and store.trajectory_dir == folder
    with pytest.raises(StoreError, match="must not end with '-trajectories'"):
        Store.create_or_open(tmp_path / "y.sqlite-trajectories")


def test_a_database_of_the_previous_version_keeps_its_parquet_folder(tmp_path: Path):
    db = tmp_path / "old.sqlite"
    Store.create_or_open(db).close()
    with sqlite3.connect(db) as connection:  # as the previous version made it
        connection.execute("DELETE FROM meta WHERE key = 'trajectory_dir'")
    connection.close()
    assert _write_one(db) == tmp_path / "old.parquet" == trajectory_dir(db)
    assert not (tmp_path / "old.sqlite-trajectories").exists()
    legacy = tmp_path / "x.parquet"  # the previous version's clash: folder == database
    shutil.copy(db, legacy)
    with pytest.raises(StoreError, match="a folder of its own name"):
        Store.open(legacy)


# --- a trajectory that goes missing or wrong ----------------------------------------------------

SHORT = Scenario(t_end=3.0, t_move=2.5)
TINY = Grid(name="tiny", radii=(0.2,), k1s=(10.0, 40.0), k2s=(5.0, 10.0))


def test_a_missing_or_swapped_trajectory_is_reported_and_resimulated(tmp_path: Path):
    db = tmp_path / "sweep.sqlite"
    with Store.create_or_open(db) as store:
        first = run_sweep(store, TINY, SHORT, execution=Execution(jobs=1))
        assert first.simulated == 4
        runs = store.runs_frame().sort_values("run_id")
        lost, intact, overwritten, _ = list(runs["run_id"])
        originals = {r: store.trajectory(r) for r in runs["run_id"]}
        rows_before = store.runs_by_id([intact])
    folder = trajectory_dir(db)
    (folder / f"{lost}.parquet").unlink()
    shutil.copy(folder / f"{intact}.parquet", folder / f"{overwritten}.parquet")

    with Store.open(db) as store:
        assert store.existing_run_ids(runs["run_id"]) == set(runs["run_id"]) - {lost, overwritten}
        with pytest.raises(StoreError, match=f"run {lost}: trajectory file missing") as caught:
            store.trajectory(lost)
        assert "rerun `cbfsweep run` with the same grid" in str(caught.value)
        with pytest.raises(StoreError, match=f"holds run {intact}, not run {overwritten}; rerun"):
            store.trajectory(overwritten)
    out = tmp_path / "out.csv"
    result = CliRunner().invoke(
        app, ["export", "--db", str(db), "--run-id", lost, "--out", str(out)]
    )
    assert result.exit_code == 2 and "trajectory file missing" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not out.exists()

    with Store.open(db) as store:  # the same sweep again: not "nothing to do"
        again = run_sweep(store, TINY, SHORT, execution=Execution(jobs=1))
        assert not again.nothing_to_do and again.simulated == 2
        assert store.existing_run_ids(runs["run_id"]) == set(runs["run_id"])
        for run, trajectory in originals.items():
            pd.testing.assert_frame_equal(store.trajectory(run), trajectory)
        assert store.runs_by_id([intact]) == rows_before  # a sound run is never rewritten
        assert len(store.runs_frame()) == 4
        assert run_sweep(store, TINY, SHORT, execution=Execution(jobs=1)).nothing_to_do


def test_only_a_run_whose_trajectory_was_bad_is_replaced(tmp_path: Path):
    db = _database(tmp_path / "r.sqlite", n=10)
    with Store.open(db) as store:
        sweep_id = int(store.sweeps_frame().loc[0, "id"])
        sound, damaged = store.runs_by_id(store.runs_frame()["run_id"][:2]).values()
        store.trajectory_path(damaged["run_id"]).unlink()
        again = [
            RunRecord(
                row["run_id"],
                row["scenario_hash"],
                "closed-form",
                RunSpec(row["r_o"], row["k1"], row["k2"]),
                "good",
                None,
                dataclasses.replace(METRICS, ctrl_effort=1.0),
                np.zeros((2, len(TRAJECTORY_COLUMNS))),
            )
            for row in (sound, damaged)
        ]
        assert store.write_results(again, sweep_id) == 1
        after = store.runs_by_id([sound["run_id"], damaged["run_id"]])
        assert after[sound["run_id"]]["ctrl_effort"] == sound["ctrl_effort"]
        assert after[damaged["run_id"]]["ctrl_effort"] == 1.0
        assert store.trajectory_problem(damaged["run_id"]) is None


def test_the_fast_footer_check_agrees_with_pyarrow(tmp_path: Path):
    db = _database(tmp_path / "f.sqlite", n=10)
    with Store.open(db) as store:
        ids = list(store.runs_frame()["run_id"])
        for run in ids:
            path = store.trajectory_path(run)
            assert pq.read_schema(path).metadata[b"run_id"].decode() == run
            other = ids[1] if run == ids[0] else ids[0]
            assert footer_names(path, run) and not footer_names(path, other)
        truncated = store.trajectory_path(ids[0])
        truncated.write_bytes(truncated.read_bytes()[:-100])
        problem = store.trajectory_problem(ids[0])
        assert problem is not None and "unreadable" in problem


@pytest.mark.parametrize("r_o", [math.nan, math.inf, -math.inf, "0.2", True])
def test_a_filter_that_sqlite_would_read_as_no_filter_is_refused(tmp_path: Path, r_o: object):
    db = _database(tmp_path / "f.sqlite", n=10)
    with Store.open(db, read_only=True) as store:
        with pytest.raises(StoreError, match="r_o filter must be a finite number"):
            store.runs_frame(r_o=r_o)  # type: ignore[arg-type]
        with pytest.raises(StoreError, match="r_o filter must be a finite number"):
            store.export_runs(tmp_path / "out.csv", r_o=r_o)  # type: ignore[arg-type]
        assert len(store.runs_frame(r_o=0.2)) == 10
    assert not (tmp_path / "out.csv").exists()


def test_a_store_dropped_without_close_frees_the_lock(tmp_path: Path):
    db = _database(tmp_path / "d.sqlite", n=10)
    store = Store.open(db)
    with pytest.raises(StoreError, match="already open for writing in this process"):
        Store.open(db)
    store.connection.close()
    del store
    gc.collect()
    Store.open(db).close()
