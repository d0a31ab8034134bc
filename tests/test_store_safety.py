"""The store under hostile input (issue 9): any file name, nothing touched by a refusal."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cbfsweep.config import Scenario
from cbfsweep.exceptions import StoreError
from cbfsweep.store import RESERVED_SUFFIXES, Store

SCENARIO = Scenario(t_end=3.0, t_move=2.5)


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
    import subprocess
    import sys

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
