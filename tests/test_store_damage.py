"""Stored data that was damaged, lost or reached by another name: refused in one line, never
made worse (readers on a damaged file, a creation on a full disk, a database behind a link)."""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest
from model_db import FakeRun, build_db
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import Scenario
from cbfsweep.exceptions import StoreError
from cbfsweep.pipeline.grids import Grid
from cbfsweep.pipeline.sweep import Execution, run_sweep
from cbfsweep.results import database
from cbfsweep.results.store import Store, trajectory_dir
from cbfsweep.results.trajectories import footer_names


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


def checksums(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder`` (links followed), by relative path."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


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


# --- a database created on a full disk ----------------------------------------------------------


@pytest.fixture()
def small_disk(tmp_path: Path):
    """A tmpfs folder whose size the test sets (``resize(kib)``); skipped where mount is refused."""
    folder = tmp_path / "small"
    folder.mkdir()
    if shutil.which("mount") is None or os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    made = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True
    )
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.decode().strip()}")

    def resize(kib: int, keep: bool = False) -> Path:
        """Empty the folder and make it ``kib`` KiB; ``keep``: keep it and add 1 MiB."""
        if keep:
            kib += 1024
        else:
            for entry in folder.iterdir():
                entry.unlink()
        subprocess.run(["mount", "-o", f"remount,size={kib}k", str(folder)], check=True)
        return folder

    try:
        yield resize
    finally:
        subprocess.run(["umount", "--lazy", str(folder)], check=True)


def test_a_database_created_on_a_full_disk_is_whole_or_absent(small_disk):
    outcomes = set()
    for kib in (8, 40, 64, 72, 80, 100, 120, 140, 160, 200):
        folder = small_disk(kib)
        db = folder / "x.sqlite"
        try:
            Store.create_or_open(db).close()
        except StoreError as exc:
            assert str(db) in str(exc) and "the disk is full" in str(exc), exc
            assert sorted(p.name for p in folder.iterdir()) == [], kib
            outcomes.add("refused")
            continue
        names = sorted(p.name for p in folder.iterdir())
        assert names == ["x.sqlite", "x.sqlite.lock"], (kib, names)
        small_disk(kib, keep=True)  # room again: the database is whole and takes a write
        with Store.open(db) as store:
            store.add_scenario(Scenario())
        with Store.open(db, read_only=True) as store:
            assert len(store.query("SELECT * FROM scenarios")) == 1
        outcomes.add("created")
    assert outcomes == {"refused", "created"}  # the sizes cross the disk-full boundary


def test_a_creation_that_fails_at_its_fsync_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(database.os, "fsync", full)
    db = tmp_path / "x.sqlite"
    with pytest.raises(StoreError, match="cannot create the database: No space left on device"):
        Store.create_or_open(db)
    assert list(tmp_path.iterdir()) == []


def test_a_new_database_whose_first_open_fails_is_removed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    def refuse(cls: type[Store], path: Path, lock: object) -> Store:
        raise StoreError(f"{path}: cannot open for writing: the disk is full")

    monkeypatch.setattr(Store, "_open_for_writing", classmethod(refuse))
    with pytest.raises(StoreError, match="the disk is full"):
        Store.create_or_open(tmp_path / "x.sqlite")
    assert list(tmp_path.iterdir()) == []


# --- a database reached through a symbolic link -------------------------------------------------

SHORT = Scenario(t_end=1.0, t_move=0.8)
TINY = Grid(name="tiny", radii=(0.2,), k1s=(10.0, 40.0), k2s=(5.0,))


def test_a_database_behind_a_link_is_the_database_itself(tmp_path: Path):
    real = tmp_path / "real" / "x.sqlite"
    with Store.create_or_open(real) as store:
        assert run_sweep(store, TINY, SHORT, execution=Execution(jobs=1)).simulated == 2
    folder = real.with_name("x.sqlite-trajectories")
    before = sorted(p.name for p in folder.iterdir())
    (tmp_path / "elsewhere").mkdir()
    link = tmp_path / "elsewhere" / "link.db"
    link.symlink_to(real)
    linked_folder = tmp_path / "linked"
    linked_folder.symlink_to(real.parent, target_is_directory=True)
    for name in (link, linked_folder / "x.sqlite"):
        assert trajectory_dir(name) == folder
        with Store.open(name, read_only=True) as store:
            assert store.trajectory_dir == folder
        with Store.open(name) as store:  # one lock for every name: the second writer waits
            assert store.trajectory_dir == folder
            for other in (real, link, linked_folder / "x.sqlite"):
                with pytest.raises(StoreError, match="already open for writing"):
                    Store.open(other)
            again = run_sweep(
                store, TINY, SHORT, execution=Execution(jobs=1)
            )  # every run found: none again
            assert again.nothing_to_do and again.simulated == 0
    assert sorted(p.name for p in folder.iterdir()) == before
    assert sorted(p.name for p in link.parent.iterdir()) == ["link.db"]  # no lock, no folder
    result = CliRunner().invoke(app, ["runs", "--db", str(link), "--json"])
    assert result.exit_code == 0 and '"count": 2' in result.stdout


# --- an export onto the database's own files ----------------------------------------------------


def test_an_export_onto_the_databases_own_files_is_refused(tmp_path: Path):
    db = tmp_path / "x.sqlite"
    with Store.create_or_open(db) as store:
        run_sweep(store, TINY, SHORT, execution=Execution(jobs=1))
        first, second = sorted(store.runs_frame()["run_id"])
        folder = store.trajectory_dir
    (tmp_path / "alias").symlink_to(folder, target_is_directory=True)
    before = checksums(tmp_path)
    targets = [
        (["--run-id", first], folder / f"{second}.parquet"),  # another run's trajectory
        (["--run-id", first], folder / f"{first}.parquet"),  # its own
        ([], folder / f"{first}.parquet"),  # the runs table over a trajectory
        ([], folder / "new.csv"),
        ([], tmp_path / "alias" / f"{second}.parquet"),
        ([], tmp_path / "x.sqlite-wal.csv"),  # only a name like it: allowed below
    ]
    for extra, out in targets[:-1]:
        result = CliRunner().invoke(app, ["export", "--db", str(db), "--out", str(out), *extra])
        assert result.exit_code == 2, (out, result.output)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "must not overwrite stored results" in lines[0], lines
        assert checksums(tmp_path) == before
    with Store.open(db, read_only=True) as store:
        for out in (db, Path(f"{db}-wal"), tmp_path / "x.sqlite.lock"):
            with pytest.raises(StoreError, match="is a file of the database"):
                store.export_runs(out)
    assert checksums(tmp_path) == before
    result = CliRunner().invoke(app, ["export", "--db", str(db), "--out", str(targets[-1][1])])
    assert result.exit_code == 0 and targets[-1][1].is_file()
    with Store.open(db) as store:
        assert run_sweep(store, TINY, SHORT, execution=Execution(jobs=1)).nothing_to_do


# --- a trajectory folder that cannot take a file ------------------------------------------------


def _sweep_rows(db: Path) -> int:
    with Store.open(db, read_only=True) as store:
        return len(store.sweeps_frame())


def test_a_trajectory_folder_that_cannot_take_a_file_is_refused_before_any_run(tmp_path: Path):
    db = tmp_path / "x.sqlite"
    Store.create_or_open(db).close()
    folder = tmp_path / "x.sqlite-trajectories"
    folder.write_bytes(b"a file where the folder should be")  # refuses root as well
    args = ["run", "--grid", "smoke", "--db", str(db)]
    for _ in range(2):
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 2, result.output
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "is not a folder, so no run can be stored" in lines[0]
        assert _sweep_rows(db) == 0  # no unfinished sweep row, attempt after attempt
    with Store.open(db, read_only=True) as store:
        assert len(store.runs_frame()) == 0 and len(store.query("SELECT * FROM scenarios")) == 0
    assert folder.read_bytes() == b"a file where the folder should be"


def test_a_read_only_trajectory_folder_is_refused_before_any_run(tmp_path: Path):
    db = tmp_path / "x.sqlite"
    with Store.create_or_open(db) as store:
        folder = store.trajectory_dir
        folder.mkdir()
        folder.chmod(0o500)
        try:
            if os.access(folder, os.W_OK):
                pytest.skip("this user writes into a read-only folder (root)")
            with pytest.raises(StoreError, match="cannot write the trajectories of"):
                run_sweep(store, TINY, SHORT, execution=Execution(jobs=1))
            assert len(store.sweeps_frame()) == 0 and len(store.runs_frame()) == 0
        finally:
            folder.chmod(0o700)


# --- a trajectory whose content changed under an intact footer ----------------------------------


def _flip_a_data_page(path: Path) -> None:
    """Invert 64 bytes in the middle of a Parquet file: its column data, not its footer."""
    data = bytearray(path.read_bytes())
    footer = int.from_bytes(data[-8:-4], "little") + 8
    middle = (len(data) - footer) // 2
    assert middle + 64 < len(data) - footer
    data[middle : middle + 64] = bytes(b ^ 0xFF for b in data[middle : middle + 64])
    path.write_bytes(bytes(data))


def test_a_trajectory_damaged_under_an_intact_footer_is_resimulated_and_never_exported(
    tmp_path: Path,
):
    db = tmp_path / "x.sqlite"
    with Store.create_or_open(db) as store:
        run_sweep(store, TINY, SHORT, execution=Execution(jobs=1))
        ids = sorted(store.runs_frame()["run_id"])
        damaged, sound = ids
        original = store.trajectory(damaged)
        path = store.trajectory_path(damaged)
    _flip_a_data_page(path)
    assert footer_names(path, damaged)  # the footer check alone would pass it
    with Store.open(db, read_only=True) as store:
        assert store.existing_run_ids(ids) == {sound}
        assert "trajectory file damaged" in str(store.trajectory_problem(damaged))
    out = tmp_path / "traj.csv"
    result = CliRunner().invoke(
        app, ["export", "--db", str(db), "--run-id", damaged, "--out", str(out)]
    )
    assert result.exit_code == 2 and not out.exists()
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and f"run {damaged}: trajectory file damaged" in lines[0], lines
    sound_bytes = Path(str(path).replace(damaged, sound)).read_bytes()
    with Store.open(db) as store:
        again = run_sweep(store, TINY, SHORT, execution=Execution(jobs=1))
        assert (again.simulated, again.nothing_to_do) == (1, False)  # that run only
        pd.testing.assert_frame_equal(store.trajectory(damaged), original)
        assert store.existing_run_ids(ids) == set(ids)
        assert run_sweep(store, TINY, SHORT, execution=Execution(jobs=1)).nothing_to_do
    assert Path(str(path).replace(damaged, sound)).read_bytes() == sound_bytes


def test_a_run_stored_without_a_checksum_is_checked_by_its_footer(tmp_path: Path):
    db = tmp_path / "x.sqlite"
    with Store.create_or_open(db) as store:
        run_sweep(store, TINY, SHORT, execution=Execution(jobs=1))
        ids = sorted(store.runs_frame()["run_id"])
        (count,) = store.connection.execute("SELECT count(*) FROM trajectory_checksums").fetchone()
        assert count == 2
        store.connection.execute("DELETE FROM trajectory_checksums")  # as version 3 stored it
        first = store.trajectory_path(ids[0])
    with Store.open(db, read_only=True) as store:
        assert store.existing_run_ids(ids) == set(ids)
    shutil.copy(first, Path(str(first).replace(ids[0], ids[1])))  # another run's file
    with Store.open(db, read_only=True) as store:
        assert store.existing_run_ids(ids) == {ids[0]}
        assert f"holds run {ids[0]}, not run {ids[1]}" in str(store.trajectory_problem(ids[1]))
