"""The results database: one SQLite file plus a folder of per-run Parquet trajectories.

``results/paper.sqlite`` holds the tables of ``sql/schema.sql`` (the single source of truth);
``results/paper.sqlite-trajectories/<run_id>.parquet`` holds each run's trajectory (a database
made before the folder was named in ``meta``: ``results/paper.parquet/``). This is the only
module that touches files of results. Layout, columns, units, writers, readers and resume
semantics: ``docs/results.md``.

Invariants:
- a row in ``runs`` always has its trajectory file (except status ``failed``, which has
  none): the file is written under a temporary name, synced and renamed before the row's
  transaction commits; a file deleted or copied over later is detected (its Parquet metadata
  names its run), never served, and its run is simulated again by the next sweep;
- a run_id is stored at most once: runs are shared across sweeps; a stored row is replaced
  only by the retry of a ``failed`` run or the re-simulation of a run whose file was bad;
- a file that is missing, not SQLite, not a cbfsweep database, damaged or of another schema
  version is refused with :class:`StoreError` and never modified;
- one writer at a time (:class:`WriteLock`); readers take no lock.
"""

from __future__ import annotations

import errno
import fcntl
import functools
import json
import logging
import math
import os
import re
import sqlite3
import sys
import sysconfig
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .config import RunSpec, Scenario, scenario_from_dict, scenario_hash
from .exceptions import StoreError
from .simulate import TRAJECTORY_COLUMNS, Metrics, RunResult

logger = logging.getLogger(__name__)


def _sql_dir() -> Path:
    """``sql/`` of the source tree (editable install), else the one a wheel installed."""
    in_tree = Path(__file__).resolve().parent.parent / "sql"
    installed = Path(sysconfig.get_path("data")) / "share" / "cbfsweep" / "sql"
    return in_tree if (in_tree / "schema.sql").is_file() or not installed.is_dir() else installed


SQL_DIR = _sql_dir()
SCHEMA_PATH = SQL_DIR / "schema.sql"
QUERIES_DIR = SQL_DIR / "queries"
APPLICATION_ID = "cbfsweep"
STATUSES = ("good", "collided", "stalled", "diverged", "failed")

METRIC_COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(Metrics))
RUN_COLUMNS: tuple[str, ...] = (
    "run_id",
    "sweep_id",
    "scenario_hash",
    "solver",
    "r_o",
    "k1",
    "k2",
    "status",
    "error",
    *METRIC_COLUMNS,
    "created_at",
)
_BOOL_COLUMNS = tuple(f.name for f in fields(Metrics) if f.type in ("bool", bool))
_INT_COLUMNS = tuple(f.name for f in fields(Metrics) if f.type in ("int", int))
_FLOAT_COLUMNS = (
    "r_o",
    "k1",
    "k2",
    *(f.name for f in fields(Metrics) if f.type in ("float", float)),
)
# A stored run is never changed, except a 'failed' one by a retry that did not fail, and one
# whose trajectory file was found missing or another run's (_REPLACE_RUN) by its re-simulation.
_INSERT_RUN = (
    f"INSERT INTO runs ({', '.join(RUN_COLUMNS)}) "
    f"VALUES ({', '.join(':' + c for c in RUN_COLUMNS)}) "
    f"ON CONFLICT (run_id) DO UPDATE SET "
    f"{', '.join(f'{c} = excluded.{c}' for c in RUN_COLUMNS if c != 'run_id')} "
)
_UPSERT_RUN = _INSERT_RUN + "WHERE runs.status = 'failed' AND excluded.status <> 'failed'"
_REPLACE_RUN = _INSERT_RUN + "WHERE excluded.status <> 'failed'"
_RERUN_HINT = (
    "rerun `cbfsweep run` with the same grid (or the search that made it) to re-simulate it"
)
_SQLITE_HEADER = b"SQLite format 3\x00"
#: Endings of the files SQLite keeps beside a database: a database of such a name would be
#: taken for (and overwritten as) another database's file.
RESERVED_SUFFIXES = ("-wal", "-shm", "-journal", ".lock", "-trajectories")
#: ``meta`` key naming the trajectory folder (``{name}`` = the database's file name).
TRAJECTORY_DIR_KEY = "trajectory_dir"
_QUERY_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")
_CHUNK = 500

#: Units of the trajectory columns (also stored in each Parquet file's metadata).
TRAJECTORY_UNITS: dict[str, str] = {
    "t": "s",
    **{f"q_{i}": "rad" for i in range(6)},
    **{f"v_{i}": "rad/s" for i in range(6)},
    **{f"tau_{i}": "N·m" for i in range(6)},
    **{f"tau_qp_{i}": "N·m" for i in range(6)},
    **{f"p_ee_{a}": "m" for a in "xyz"},
    **{f"p_d_{a}": "m" for a in "xyz"},
    "h": "m²",
}


def now_utc() -> str:
    """The current time as ISO 8601 UTC, to the millisecond."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


@dataclass(frozen=True)
class RunRecord:
    """One finished run as the store writes it: the runs row and its trajectory.

    Attributes:
        run_id: Content-derived id (:func:`cbfsweep.config.run_id`).
        scenario_hash: :func:`cbfsweep.config.scenario_hash` of its scenario.
        solver: The resolved QP path.
        spec: r_o, κ1, κ2.
        status: One of :data:`STATUSES`.
        error: Why the run failed or diverged, else None.
        metrics: The metrics, None when the run raised (status ``failed``).
        trajectory: Samples, shape (n_log, 32) in :data:`TRAJECTORY_COLUMNS` order, or None.
    """

    run_id: str
    scenario_hash: str
    solver: str
    spec: RunSpec
    status: str
    error: str | None
    metrics: Metrics | None
    trajectory: npt.NDArray[np.float64] | None

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise StoreError(f"status must be one of {', '.join(STATUSES)}, got {self.status!r}")
        if self.status != "failed" and (self.metrics is None or self.trajectory is None):
            raise StoreError(
                f"run {self.run_id}: status {self.status} needs metrics and a trajectory"
            )

    @classmethod
    def from_result(cls, result: RunResult, scenario_hash: str) -> RunRecord:
        """The record of a run that finished (status = its outcome, possibly ``diverged``)."""
        m = result.metrics
        error = None
        if m.outcome == "diverged":
            error = f"the state became non-finite after {m.steps} steps"
        return cls(
            result.run_id,
            scenario_hash,
            result.solver,
            result.spec,
            m.outcome,
            error,
            m,
            result.trajectory,
        )

    @classmethod
    def failed(
        cls, run_id: str, scenario_hash: str, solver: str, spec: RunSpec, error: str
    ) -> RunRecord:
        """The record of a run that raised: no metrics, no trajectory."""
        return cls(run_id, scenario_hash, solver, spec, "failed", error, None, None)

    def as_row(self, sweep_id: int, created_at: str) -> dict[str, Any]:
        """The ``runs`` row (booleans as 0/1; NaN becomes NULL in SQLite)."""
        row: dict[str, Any] = {
            "run_id": self.run_id,
            "sweep_id": sweep_id,
            "scenario_hash": self.scenario_hash,
            "solver": self.solver,
            "r_o": self.spec.r_o,
            "k1": self.spec.k1,
            "k2": self.spec.k2,
            "status": self.status,
            "error": self.error,
        }
        metrics = self.metrics.as_dict() if self.metrics is not None else {}
        for name in METRIC_COLUMNS:
            value = metrics.get(name)
            if isinstance(value, bool):
                value = int(value)
            row[name] = value
        if self.metrics is None:
            row["good_run"] = 0
        row["created_at"] = created_at
        return row


def schema_sql() -> str:
    """The text of ``sql/schema.sql``."""
    try:
        return SCHEMA_PATH.read_text(encoding="utf-8")
    except OSError as exc:
        raise StoreError(f"cannot read the database schema {SCHEMA_PATH}: {exc}") from None


def expected_schema_version() -> str:
    """The ``schema_version`` that ``sql/schema.sql`` writes (applied to a memory database)."""
    return _schema_facts()[0]


@functools.cache
def _schema_facts() -> tuple[str, tuple[str, ...], dict[str, str]]:
    """``schema_version``, the tables and indexes and the ``meta`` rows that
    ``sql/schema.sql`` creates."""
    memory = sqlite3.connect(":memory:")
    try:
        memory.executescript(schema_sql())
        meta = dict(memory.execute("SELECT key, value FROM meta").fetchall())
        version = meta["schema_version"]
        names = memory.execute(
            "SELECT name FROM sqlite_master WHERE type IN ('table', 'index') "
            "AND name NOT LIKE 'sqlite_%' ORDER BY name"
        ).fetchall()
    finally:
        memory.close()
    return str(version), tuple(n for (n,) in names), meta


def sqlite_reason(exc: sqlite3.Error) -> str:
    """What went wrong, in plain words, followed by SQLite's own message."""
    name = getattr(exc, "sqlite_errorname", None) or ""
    plain = next((words for prefix, words in _PLAIN_REASONS if name.startswith(prefix)), None)
    return f"{plain} (SQLite: {exc})" if plain else f"SQLite: {exc}"


_PLAIN_REASONS = (
    ("SQLITE_FULL", "the disk is full"),
    ("SQLITE_IOERR", "an input/output error of the disk or file system"),
    ("SQLITE_CORRUPT", "the database file is damaged"),
    ("SQLITE_NOTADB", "the database file is damaged"),
    ("SQLITE_READONLY", "the database is read-only"),
    ("SQLITE_BUSY", "another process holds the database"),
    ("SQLITE_LOCKED", "another connection holds the database"),
    ("SQLITE_CANTOPEN", "SQLite cannot open the database or the files beside it"),
    ("SQLITE_NOMEM", "out of memory"),
)


@contextmanager
def _sqlite_errors(what: str) -> Iterator[None]:
    """Turn an ``sqlite3.Error`` into ``StoreError("<what>: <plain reason>")``."""
    try:
        yield
    except sqlite3.Error as exc:
        raise StoreError(f"{what}: {sqlite_reason(exc)}") from None


def query_sql(name: str) -> str:
    """The text of the named query ``sql/queries/<name>.sql``."""
    path = QUERIES_DIR / f"{name}.sql"
    if not path.is_file():
        available = sorted(p.stem for p in QUERIES_DIR.glob("*.sql"))
        raise StoreError(f"no named query {name!r}; available: {', '.join(available)}")
    return path.read_text(encoding="utf-8")


def trajectory_dir(db_path: Path | str) -> Path:
    """The Parquet folder of a database, as :attr:`Store.trajectory_dir` finds it.

    ``x/paper.sqlite`` -> ``x/paper.sqlite-trajectories`` for a database that names it in
    ``meta`` (every database made by this version) and for a path with no database yet;
    ``x/paper.parquet`` for one made by an earlier version (no ``meta`` row).
    """
    path = Path(db_path)
    if path.is_file():
        try:
            with Store.open(path, read_only=True) as store:
                return store.trajectory_dir
        except StoreError:
            pass  # not a cbfsweep database: it has no folder; name the one it would get
    return _trajectory_folder(path, _schema_facts()[2])


def _trajectory_folder(path: Path, meta: Mapping[str, str]) -> Path:
    """The folder ``meta`` names for the database at ``path`` (``{name}`` = its file name).

    Without the key (a database of an earlier version) the folder is the one that version
    used, the database's name with the suffix ``.parquet``. The folder's name derives from the
    full file name, so ``x.sqlite`` and ``x.db`` never share one, and is never the database.
    """
    template = meta.get(TRAJECTORY_DIR_KEY)
    if template is None:
        folder = path.with_suffix(".parquet")
    else:
        name = template.replace("{name}", path.name)
        if not name or "/" in name or "\x00" in name or name in (".", "..", path.name):
            raise StoreError(
                f"{path}: {_DAMAGED} (meta {TRAJECTORY_DIR_KEY} = {template!r} "
                "is not a folder name beside it)"
            )
        folder = path.with_name(name)
    if folder == path:
        raise StoreError(
            f"{path}: this database, made by an earlier cbfsweep, would keep its trajectories "
            f"in a folder of its own name; rename it (e.g. to {path.stem}.sqlite) and its "
            f"folder, if any, together"
        )
    return folder


def sqlite_uri(path: Path | str, **params: str) -> str:
    """The SQLite URI of ``path`` with query ``params`` (``mode="ro"``, ...).

    The absolute path is percent-escaped byte by byte (``%``, ``#``, ``?``, spaces, non-ASCII,
    ...), so any name a filesystem allows opens that file and no other.
    """
    escaped = quote(os.fsencode(Path(path).absolute()), safe="/")
    query = "&".join(f"{key}={value}" for key, value in params.items())
    return f"file:{escaped}?{query}" if query else f"file:{escaped}"


def _check_new_name(path: Path) -> None:
    """Refuse to create a database whose name is that of another database's own file."""
    if path.name.startswith(".") and _CREATING.search(path.name):
        raise StoreError(
            f"{path}: a database name must not look like the temporary file of a database "
            "being created (.<name>.creating-<pid>); choose another name"
        )
    for suffix in RESERVED_SUFFIXES:
        if path.name.lower().endswith(suffix):
            raise StoreError(
                f"{path}: a database name must not end with {suffix!r}: that is the name of "
                "a file SQLite or cbfsweep keeps beside another database; choose another name"
            )


def _check_file(path: Path) -> None:
    """Refuse (without opening it in SQLite) anything that is not an SQLite database file."""
    if not path.exists():
        raise StoreError(f"{path}: no such database (cbfsweep run --db {path} creates one)")
    if not path.is_file():
        raise StoreError(f"{path}: not a file")
    try:
        with path.open("rb") as handle:
            header = handle.read(len(_SQLITE_HEADER))
    except OSError as exc:
        raise StoreError(f"{path}: cannot read: {exc}") from None
    if header != _SQLITE_HEADER:
        raise StoreError(f"{path}: not an SQLite database, so not a cbfsweep results database")


def _check_database(connection: sqlite3.Connection, path: Path) -> dict[str, str]:
    """Refuse a foreign, other-version, damaged or incomplete database; its ``meta`` rows.

    Foreign (no ``meta`` table, or another application_id), damaged (SQLite reports
    corruption, ``PRAGMA quick_check`` is not ``ok``, or a table of the schema is missing) and
    unreadable (read-only folder, I/O error) are told apart, each with its own message.
    """
    try:
        rows = dict(connection.execute("SELECT key, value FROM meta").fetchall())
    except sqlite3.DatabaseError as exc:
        name = getattr(exc, "sqlite_errorname", None) or ""
        if name == "SQLITE_ERROR" and "no such table" in str(exc):
            raise StoreError(
                f"{path}: an SQLite database but not a cbfsweep results database "
                f"(it has no meta table)"
            ) from None
        raise _refusal(path, exc) from None
    if rows.get("application_id") != APPLICATION_ID:
        raise StoreError(
            f"{path}: an SQLite database but not a cbfsweep results database "
            f"(meta application_id {rows.get('application_id')!r}, expected {APPLICATION_ID!r})"
        )
    expected, objects, _ = _schema_facts()
    if rows.get("schema_version") != expected:
        raise StoreError(
            f"{path}: cbfsweep database of schema version {rows.get('schema_version')}, but this "
            f"cbfsweep reads version {expected}; use a new --db file or the cbfsweep that wrote it"
        )
    try:
        problems = [r for (r,) in connection.execute("PRAGMA quick_check").fetchall()]
        present = {n for (n,) in connection.execute("SELECT name FROM sqlite_master")}
    except sqlite3.DatabaseError as exc:
        raise _refusal(path, exc) from None
    if problems != ["ok"]:
        raise StoreError(f"{path}: {_DAMAGED} (PRAGMA quick_check: {problems[0]})")
    missing = [n for n in objects if n not in present]
    if missing:
        raise StoreError(f"{path}: {_DAMAGED} (missing from the schema: {', '.join(missing)})")
    return rows


_DAMAGED = "the database file is damaged; restore it from a copy or sweep into a new --db file"


def _refusal(path: Path, exc: sqlite3.Error) -> StoreError:
    """The error of a database that cannot be opened or checked, by what SQLite reports."""
    name = getattr(exc, "sqlite_errorname", None) or ""
    if name.startswith(("SQLITE_CORRUPT", "SQLITE_NOTADB")):
        return StoreError(f"{path}: {_DAMAGED} (SQLite: {exc})")
    return StoreError(f"{path}: cannot read the database: {sqlite_reason(exc)}")


def _create(path: Path) -> None:
    """Build a new database at ``path`` under a temporary name and hard-link it into place."""
    temporary = path.with_name(f".{path.name}.creating-{os.getpid()}")
    temporary.unlink(missing_ok=True)
    try:
        with sqlite3.connect(
            sqlite_uri(temporary, mode="rwc"), uri=True, isolation_level=None
        ) as connection:
            connection.execute("PRAGMA journal_mode = WAL")
            connection.executescript(f"BEGIN;\n{schema_sql()}\nCOMMIT;")
        connection.close()
        try:  # a hard link never replaces a database someone created meanwhile
            os.link(temporary, path)
            logger.info("created %s", path)
        except FileExistsError:
            pass
        finally:
            temporary.unlink(missing_ok=True)
    except (sqlite3.Error, OSError) as exc:
        for leftover in (temporary, *(Path(f"{temporary}{s}") for s in RESERVED_SUFFIXES[:3])):
            _remove_quietly(leftover)
        reason = sqlite_reason(exc) if isinstance(exc, sqlite3.Error) else exc.strerror
        raise StoreError(f"{path}: cannot create the database: {reason}") from None


def _check_writable(path: Path) -> None:
    """Refuse a writer, before it takes the lock, where the file or its folder is read-only."""
    if not os.access(path.parent, os.W_OK):
        raise StoreError(
            f"{path}: the folder {path.parent} is read-only, so the database cannot be written "
            "(read-only commands such as runs, export and report work on it)"
        )
    if path.exists() and not os.access(path, os.W_OK):
        raise StoreError(
            f"{path}: the database file is read-only, so it cannot be written "
            "(read-only commands such as runs, export and report work on it)"
        )


def _connect_read_only(path: Path, uri: str) -> sqlite3.Connection:
    try:
        return sqlite3.connect(uri, uri=True, isolation_level=None, timeout=30.0)
    except sqlite3.Error as exc:
        raise _refusal(path, exc) from None


def _connect_immutable(path: Path) -> sqlite3.Connection:
    """A read-only folder: SQLite cannot make the ``-shm`` WAL index. Reading the file as
    immutable is exact unless a ``-wal`` file holds changes not yet folded into it."""
    wal = Path(f"{path}-wal")
    if wal.exists() and wal.stat().st_size > 0:
        raise StoreError(
            f"{path}: {wal.name} holds changes not yet in the database file, and SQLite cannot "
            "read them in this read-only folder; open the database once where it is writable"
        )
    logger.debug("%s: read-only folder, reading the file as immutable", path)
    connection = _connect_read_only(path, sqlite_uri(path, mode="ro", immutable="1"))
    connection.execute("PRAGMA query_only = ON")
    return connection


class WriteLock:
    """The exclusive write lock of a database: ``flock`` on ``<db name>.lock`` beside it.

    Held from :meth:`Store.open` (writable) or :meth:`Store.create_or_open` until
    :meth:`Store.close`; the operating system releases it when the process dies, however it
    dies. The file holds the holder's pid and command line, for the message of a refused
    second writer. Readers take no lock.
    """

    def __init__(self, path: Path, fd: int, created: bool) -> None:
        self.path = path
        self._fd: int | None = fd
        self._created = created

    @classmethod
    def acquire(cls, db_path: Path) -> WriteLock:
        """Take the lock of ``db_path`` without waiting.

        Raises:
            StoreError: The folder is read-only, or another process holds the lock (its pid
                and command are in the message).
        """
        path = lock_path(db_path)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            created = True
        except FileExistsError:
            created = False
            fd = -1
        except OSError as exc:
            raise _lock_error(db_path, path, exc) from None
        if fd < 0:
            try:
                fd = os.open(path, os.O_RDWR)
            except OSError as exc:
                raise StoreError(
                    f"{db_path}: cannot open its lock file {path.name}: {exc.strerror}"
                ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _read_holder(fd)
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES) and holder.startswith(
                f"pid {os.getpid()}:"
            ):
                raise StoreError(
                    f"{db_path}: already open for writing in this process ({holder}); "
                    "close that Store first"
                ) from None
            if exc.errno in (errno.EAGAIN, errno.EACCES):
                raise StoreError(
                    f"{db_path}: another process is writing this database ({holder}); wait for "
                    "it to finish or stop it (read-only commands work meanwhile)"
                ) from None
            raise StoreError(f"{db_path}: cannot lock {path.name}: {exc.strerror}") from None
        command = " ".join(sys.argv).replace("\n", " ")[:500]
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n{command}\n".encode(errors="replace"), 0)
        except OSError as exc:  # the lock holds all the same
            logger.debug("cannot record the holder in %s: %s", path, exc)
        return cls(path, fd, created)

    def release(self, *, refused: bool = False) -> None:
        """Release the lock; ``refused``: the open failed, so remove a lock file it created."""
        if self._fd is None:
            return
        if refused and self._created:
            _remove_quietly(self.path)
        os.close(self._fd)
        self._fd = None

    def __del__(self) -> None:  # a Store dropped without close (a notebook) frees the lock
        self.release()


def lock_path(db_path: Path | str) -> Path:
    """The write-lock file of a database: ``x/paper.sqlite`` -> ``x/paper.sqlite.lock``."""
    db_path = Path(db_path)
    return db_path.with_name(f"{db_path.name}.lock")


def _lock_error(db_path: Path, path: Path, exc: OSError) -> StoreError:
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return StoreError(
            f"{db_path}: the folder {db_path.parent} is read-only, so the database cannot be "
            "written (read-only commands such as runs, export and report work on it)"
        )
    return StoreError(f"{db_path}: cannot create the lock file {path.name}: {exc.strerror}")


def _read_holder(fd: int) -> str:
    try:
        text = os.pread(fd, 600, 0).decode(errors="replace")
    except OSError:
        text = ""
    pid, _, command = text.partition("\n")
    if not pid.strip().isdigit():
        return "pid unknown"
    command = command.strip()
    return f"pid {pid.strip()}: {command}" if command else f"pid {pid.strip()}"


class Store:
    """An open results database. Use :meth:`open` or :meth:`create_or_open`, then ``close``.

    A writable store holds the database's write lock (:class:`WriteLock`) until ``close``: one
    writer at a time, any number of readers (``read_only=True``, no lock).

    Args:
        path: The SQLite file.
        connection: Its connection (autocommit; batches use explicit transactions).
        meta: The ``meta`` rows (read from ``connection`` if None).
        read_only: Opened for reading only (writes are refused).
        lock: The write lock this store holds (None when read-only); released by ``close``.

    Attributes:
        trajectory_dir: The folder of the Parquet trajectories, as ``meta`` names it.
    """

    def __init__(
        self,
        path: Path,
        connection: sqlite3.Connection,
        *,
        meta: Mapping[str, str] | None = None,
        read_only: bool = False,
        lock: WriteLock | None = None,
    ) -> None:
        self.path = path
        self.connection = connection
        self.read_only = read_only
        self._lock = lock
        if meta is None:
            with _sqlite_errors(f"{path}: reading meta failed"):
                meta = dict(connection.execute("SELECT key, value FROM meta").fetchall())
        self.trajectory_dir = _trajectory_folder(path, meta)

    # -- opening ---------------------------------------------------------------------------

    @classmethod
    def open(cls, path: Path | str, *, read_only: bool = False) -> Store:
        """Open an existing cbfsweep database; refuse a missing, foreign or other-version file.

        Args:
            path: The SQLite file.
            read_only: Only read (``runs``, ``export``, ``report``, ...): takes no lock, works
                while another process writes, and on a read-only file, folder or mount.

        Raises:
            StoreError: The file is missing, not a cbfsweep database, damaged, of another
                schema version; or (writing) read-only, or being written by another process
                (the message names its pid).
        """
        path = Path(path)
        _check_file(path)
        if read_only:
            return cls._open_read_only(path)
        _check_writable(path)
        lock = WriteLock.acquire(path)
        try:
            return cls._open_for_writing(path, lock)
        except BaseException:
            lock.release(refused=True)
            raise

    @classmethod
    def _open_for_writing(cls, path: Path, lock: WriteLock) -> Store:
        try:
            connection = sqlite3.connect(
                sqlite_uri(path, mode="rw"), uri=True, isolation_level=None, timeout=30.0
            )
        except sqlite3.Error as exc:
            raise StoreError(f"{path}: cannot open: {sqlite_reason(exc)}") from None
        try:
            meta = _check_database(connection, path)
            with _sqlite_errors(f"{path}: cannot open for writing"):
                connection.execute("PRAGMA foreign_keys = ON")
                connection.execute("PRAGMA journal_mode = WAL")
                connection.execute("PRAGMA synchronous = NORMAL")
            store = cls(path, connection, meta=meta, lock=lock)
        except BaseException:
            connection.close()
            raise
        logger.debug("opened %s for writing", path)
        store._remove_stale_temporaries()
        return store

    @classmethod
    def _open_read_only(cls, path: Path) -> Store:
        """A query-only connection; on a read-only file or folder ``mode=ro``, and where SQLite
        cannot make the WAL index there (a read-only folder or mount) ``immutable=1``, which
        is exact as long as no ``-wal`` file holds changes.

        Where the file and folder are writable the connection is ``mode=rw`` with ``PRAGMA
        query_only``: it cannot write either, and its close removes the ``-wal``/``-shm``
        files as a writer's does (a ``mode=ro`` connection leaves them behind).
        """
        writable = os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)
        mode = "rw" if writable else "ro"
        connection = _connect_read_only(path, sqlite_uri(path, mode=mode))
        try:
            connection.execute("PRAGMA query_only = ON")
            try:
                connection.execute("SELECT count(*) FROM sqlite_master").fetchone()
            except sqlite3.OperationalError as exc:
                if getattr(exc, "sqlite_errorname", "") != "SQLITE_CANTOPEN":
                    raise _refusal(path, exc) from None
                connection.close()
                connection = _connect_immutable(path)
            meta = _check_database(connection, path)
            store = cls(path, connection, meta=meta, read_only=True)
        except BaseException:
            connection.close()
            raise
        logger.debug("opened %s read-only", path)
        return store

    @classmethod
    def create_or_open(cls, path: Path | str) -> Store:
        """Open ``path`` for writing, or create it (and its folder) with ``sql/schema.sql``.

        A new database is built under a temporary name and renamed, so a crash never leaves a
        half-initialised file behind. The write lock is taken first, so two processes never
        create or write the same database at once.
        """
        path = Path(path)
        if path.exists():
            return cls.open(path)
        _check_new_name(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"{path}: cannot create its folder: {exc.strerror}") from None
        _check_writable(path)
        lock = WriteLock.acquire(path)
        try:
            _remove_stale_creations(path)
            if not path.exists():
                _create(path)
            return cls._open_for_writing(path, lock)
        except BaseException:
            lock.release(refused=True)
            raise

    def _remove_stale_temporaries(self) -> None:
        """Delete trajectory files half-written by a process that no longer runs."""
        if not self.trajectory_dir.is_dir():
            return
        for temporary in self.trajectory_dir.glob(".*.parquet.tmp-*"):
            pid = temporary.name.rsplit("-", 1)[-1]
            if pid.isdigit() and not _process_alive(int(pid)):
                _remove_quietly(temporary)

    def close(self) -> None:
        """Close the connection (a WAL checkpoint folds the log into the file), then release
        the write lock."""
        try:
            with _sqlite_errors(f"{self.path}: closing failed"):
                self.connection.close()
        finally:
            if self._lock is not None:
                self._lock.release()
                self._lock = None

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _require_writable(self) -> None:
        if self.read_only:
            raise StoreError(f"{self.path}: opened read-only; Store.open(path) to write")

    # -- reading ---------------------------------------------------------------------------

    def query(
        self, name_or_sql: str, params: Mapping[str, Any] | Sequence[Any] | None = None
    ) -> pd.DataFrame:
        """Run a named query (``sql/queries/<name>.sql``) or an SQL string; a DataFrame back."""
        sql = query_sql(name_or_sql) if _QUERY_NAME.fullmatch(name_or_sql) else name_or_sql
        try:
            return pd.read_sql_query(sql, self.connection, params=params)
        except (sqlite3.Error, pd.errors.DatabaseError) as exc:
            raise StoreError(f"{self.path}: query failed: {exc}") from None

    def _fetch(self, name: str, params: Mapping[str, Any]) -> list[dict[str, Any]]:
        sql = query_sql(name)
        with _sqlite_errors(f"{self.path}: query {name} failed"):
            cursor = self.connection.execute(sql, params)
            rows = cursor.fetchall()
        names = [d[0] for d in cursor.description]
        return [dict(zip(names, row, strict=True)) for row in rows]

    def runs_frame(
        self, r_o: float | None = None, status: str | None = None, sweep_id: int | None = None
    ) -> pd.DataFrame:
        """Every column of the runs (optionally of one r_o [m], status, or sweep).

        Dtypes: the metric flags are pandas ``boolean`` (NA for failed runs) except
        ``good_run`` (bool), ``qp_failures``/``steps``/``sweep_id`` ``Int64``, other numbers
        float64 (NaN where NULL).
        """
        if status is not None and status not in STATUSES:
            raise StoreError(f"status must be one of {', '.join(STATUSES)}, got {status!r}")
        if r_o is not None and (
            isinstance(r_o, bool) or not isinstance(r_o, int | float) or not math.isfinite(r_o)
        ):  # SQLite binds NaN as NULL, which the query reads as "no filter": every run
            raise StoreError(f"the r_o filter must be a finite number [m], got {r_o!r}")
        rows = self._fetch("runs", {"r_o": r_o, "status": status, "sweep_id": sweep_id})
        return _typed_frame(rows)

    def runs_by_id(self, ids: Iterable[str]) -> dict[str, dict[str, Any]]:
        """The runs rows of ``ids`` that exist, by run_id (Python values; NULL floats as NaN)."""
        out: dict[str, dict[str, Any]] = {}
        for chunk in _chunks(list(ids)):
            for row in self._fetch("runs_by_id", {"ids": json.dumps(chunk)}):
                out[row["run_id"]] = _python_row(row)
        return out

    def existing_run_ids(self, ids: Iterable[str], *, include_failed: bool = True) -> set[str]:
        """The subset of ``ids`` stored with what they need: what a sweep need not simulate.

        A run that did not fail counts only if its trajectory file is there and holds that
        run (its Parquet metadata ``run_id``; the footer alone is read): a run whose file is
        missing or another run's is left out, so the sweep simulates it again and
        :meth:`write_results` replaces it. Runs of status ``failed`` (no file) count unless
        ``include_failed`` is False.
        """
        stored = self._stored_statuses(ids)
        present = self._trajectory_names() if stored else set()
        found: set[str] = set()
        for run_id, status in stored.items():
            if status == "failed":
                if include_failed:
                    found.add(run_id)
                continue
            problem = self.trajectory_problem(run_id, present)
            if problem is None:
                found.add(run_id)
            else:
                logger.warning("run %s: %s; it is simulated again", run_id, problem)
        return found

    def _stored_statuses(self, ids: Iterable[str]) -> dict[str, str]:
        """Status by run_id of the stored runs among ``ids``."""
        sql = "SELECT run_id, status FROM runs WHERE run_id IN (SELECT value FROM json_each(?))"
        found: dict[str, str] = {}
        with _sqlite_errors(f"{self.path}: reading the stored run ids failed"):
            for chunk in _chunks(list(ids)):
                found.update(self.connection.execute(sql, (json.dumps(chunk),)).fetchall())
        return found

    def _trajectory_names(self) -> set[str]:
        """The names in the trajectory folder (one directory listing instead of a stat each)."""
        try:
            return {entry.name for entry in os.scandir(self.trajectory_dir)}
        except FileNotFoundError:
            return set()
        except OSError as exc:
            raise StoreError(f"{self.trajectory_dir}: cannot list: {exc.strerror}") from None

    def trajectory_problem(self, run_id: str, names: set[str] | None = None) -> str | None:
        """What is wrong with the trajectory file of a stored run, or None when it is its own.

        Checks that the file exists and that the ``run_id`` in its Parquet metadata is this
        run's, from the footer only: 0.02 s for the 1764 files of the paper sweep when the
        footer holds the run's id in the encoding pyarrow writes (:func:`_footer_names`), else
        ``pq.read_schema`` decides (0.2 ms a file).

        Args:
            run_id: A stored run that did not fail.
            names: The trajectory folder's listing, when the caller has it (else the file is
                looked up).
        """
        path = self.trajectory_path(run_id)
        missing = f"trajectory file missing ({path})"
        if names is not None and path.name not in names:
            return missing
        if _footer_names(path, run_id):
            return None
        try:
            metadata = pq.read_schema(path).metadata or {}
        except FileNotFoundError:
            return missing
        except (OSError, pa.ArrowException) as exc:
            return f"trajectory file unreadable ({path}: {exc})"
        holds = metadata.get(b"run_id", b"").decode(errors="replace")
        if holds != run_id:
            return f"{path} holds run {holds or '(no run id)'}, not run {run_id}"
        return None

    def trajectory_path(self, run_id: str) -> Path:
        """Where the trajectory of ``run_id`` is (or would be) stored."""
        return self.trajectory_dir / f"{run_id}.parquet"

    def trajectory(self, run_id: str) -> pd.DataFrame:
        """The stored trajectory of a run: columns :data:`TRAJECTORY_COLUMNS`, float64, SI."""
        rows = self.runs_by_id([run_id])
        if run_id not in rows:
            raise StoreError(f"{self.path}: no run with id {run_id!r}")
        if rows[run_id]["status"] == "failed":
            raise StoreError(f"run {run_id} failed ({rows[run_id]['error']}) and has no trajectory")
        problem = self.trajectory_problem(run_id)
        if problem is not None:
            raise StoreError(f"{self.path}: run {run_id}: {problem}; {_RERUN_HINT}")
        path = self.trajectory_path(run_id)
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowException) as exc:
            raise StoreError(f"{path}: cannot read the trajectory of run {run_id}: {exc}") from None
        return table.to_pandas().astype("float64")

    def scenario(self, scenario_hash: str) -> Scenario:
        """The scenario stored under ``scenario_hash``."""
        with _sqlite_errors(f"{self.path}: reading scenario {scenario_hash} failed"):
            row = self.connection.execute(
                "SELECT scenario_json FROM scenarios WHERE scenario_hash = ?", (scenario_hash,)
            ).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no scenario with hash {scenario_hash!r}")
        return scenario_from_dict(json.loads(row[0]), source=f"scenario {scenario_hash}")

    def export_runs(
        self,
        out: Path | str,
        r_o: float | None = None,
        status: str | None = None,
        sweep_id: int | None = None,
    ) -> int:
        """Write the runs (as :meth:`runs_frame`) to ``out`` (.parquet or .csv); the count."""
        frame = self.runs_frame(r_o=r_o, status=status, sweep_id=sweep_id)
        write_frame(frame, out)
        return len(frame)

    def export_trajectory(self, run_id: str, out: Path | str) -> int:
        """Write one run's trajectory to ``out`` (.parquet or .csv); the number of samples."""
        frame = self.trajectory(run_id)
        write_frame(frame, out)
        return len(frame)

    def sweeps_frame(self) -> pd.DataFrame:
        """Every sweep with its number of stored runs, newest first (``sweeps`` query)."""
        return self.query("sweeps")

    # -- writing ---------------------------------------------------------------------------

    def _write(self, sql: str, rows: Sequence[Mapping[str, Any]] | Sequence[Sequence[Any]]) -> int:
        """Run ``sql`` for each row in one transaction; the number of rows changed."""
        self._require_writable()
        with transaction(self.connection, f"{self.path}: write failed"):
            before = self.connection.total_changes
            self.connection.executemany(sql, rows)
            return self.connection.total_changes - before

    def add_scenario(self, scenario: Scenario) -> str:
        """Store ``scenario`` if new; its hash."""
        key = scenario_hash(scenario)
        payload = json.dumps(scenario.as_dict(), sort_keys=True)
        self._write(
            "INSERT OR IGNORE INTO scenarios (scenario_hash, scenario_json) VALUES (?, ?)",
            [(key, payload)],
        )
        return key

    def begin_sweep(
        self,
        *,
        grid_name: str,
        grid_json: str,
        scenario: Scenario,
        solver: str,
        n_runs: int,
        backend: str,
        jobs: int,
        packages: Mapping[str, str],
        git_revision: str | None,
        machine: Mapping[str, Any],
        resume: bool = True,
    ) -> int:
        """A new ``sweeps`` row, or (``resume``) the unfinished one of the same grid; its id."""
        key = self.add_scenario(scenario)
        if resume:
            previous = self.matching_sweep(grid_json, key, solver)
            if previous is not None and previous[1] is None:
                logger.info("resuming sweep %d", previous[0])
                return previous[0]
        row = {
            "grid_name": grid_name,
            "grid_json": grid_json,
            "scenario_hash": key,
            "scenario_json": json.dumps(scenario.as_dict(), sort_keys=True),
            "solver": solver,
            "packages_json": json.dumps(dict(packages), sort_keys=True),
            "git_revision": git_revision,
            "machine": json.dumps(dict(machine), sort_keys=True),
            "backend": backend,
            "jobs": jobs,
            "n_runs": n_runs,
            "started_at": now_utc(),
        }
        columns = ", ".join(row)
        self._write(
            f"INSERT INTO sweeps ({columns}) VALUES ({', '.join(':' + c for c in row)})", [row]
        )
        with _sqlite_errors(f"{self.path}: reading the new sweep's id failed"):
            (sweep_id,) = self.connection.execute("SELECT max(id) FROM sweeps").fetchone()
        return int(sweep_id)

    def matching_sweep(
        self, grid_json: str, scenario_hash: str, solver: str
    ) -> tuple[int, str | None] | None:
        """(id, finished_at) of the newest sweep of this grid, scenario and solver, or None."""
        rows = self._fetch(
            "matching_sweep",
            {"grid_json": grid_json, "scenario_hash": scenario_hash, "solver": solver},
        )
        return (int(rows[0]["id"]), rows[0]["finished_at"]) if rows else None

    def finish_sweep(self, sweep_id: int) -> None:
        """Mark a sweep finished (every run of it is stored)."""
        self._write("UPDATE sweeps SET finished_at = ? WHERE id = ?", [(now_utc(), sweep_id)])

    def link_runs(self, sweep_id: int, ids: Iterable[str]) -> None:
        """Record that the stored runs ``ids`` belong to sweep ``sweep_id`` too."""
        self._write(
            "INSERT OR IGNORE INTO sweep_runs (sweep_id, run_id) VALUES (?, ?)",
            [(sweep_id, r) for r in ids],
        )

    def write_results(self, batch: Sequence[RunRecord], sweep_id: int) -> int:
        """Store a batch of runs in one transaction; the number of rows added or replaced.

        Each trajectory is written to a temporary name, fsynced and renamed (and the folder
        fsynced) before the transaction that adds the rows commits. A run_id already stored is
        left as it is (its Parquet file is rewritten with identical content), except that a
        ``failed`` row is replaced by a run that did not fail (a retry), and so is a row whose
        trajectory file was missing or another run's (:meth:`trajectory_problem`, checked
        before anything is written).
        """
        self._require_writable()
        if not batch:
            return 0
        started = time.perf_counter()
        stored = self._stored_statuses(r.run_id for r in batch)
        names = self._trajectory_names() if stored else set()
        damaged = {
            run_id
            for run_id, status in stored.items()
            if status != "failed" and self.trajectory_problem(run_id, names) is not None
        }
        written = [r for r in batch if r.trajectory is not None]
        if written:
            try:
                self.trajectory_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise StoreError(f"{self.trajectory_dir}: cannot create: {exc.strerror}") from None
            for record in written:
                self._write_trajectory(record)
            _fsync_dir(self.trajectory_dir)
        created_at = now_utc()
        rows = [r.as_row(sweep_id, created_at) for r in batch]
        kept = [row for row in rows if row["run_id"] not in damaged]
        replaced = [row for row in rows if row["run_id"] in damaged]
        with transaction(self.connection, f"{self.path}: writing {len(batch)} runs failed"):
            before = self.connection.total_changes
            self.connection.executemany(_UPSERT_RUN, kept)
            self.connection.executemany(_REPLACE_RUN, replaced)
            new = self.connection.total_changes - before
            self.connection.executemany(
                "INSERT OR IGNORE INTO sweep_runs (sweep_id, run_id) VALUES (?, ?)",
                [(sweep_id, r.run_id) for r in batch],
            )
        logger.debug(
            "stored %d runs (%d new) in %.3f s", len(batch), new, time.perf_counter() - started
        )
        return new

    def _write_trajectory(self, record: RunRecord) -> None:
        assert record.trajectory is not None
        trajectory = np.asarray(record.trajectory)
        if trajectory.ndim != 2 or trajectory.shape[1] != len(TRAJECTORY_COLUMNS):
            raise StoreError(
                f"run {record.run_id}: trajectory must have shape (n, {len(TRAJECTORY_COLUMNS)}), "
                f"got {trajectory.shape}"
            )
        metadata = {
            "run_id": record.run_id,
            "scenario_hash": record.scenario_hash,
            "solver": record.solver,
            "r_o": repr(record.spec.r_o),
            "k1": repr(record.spec.k1),
            "k2": repr(record.spec.k2),
            "units": json.dumps(TRAJECTORY_UNITS, ensure_ascii=False),
        }
        table = pa.table(
            {
                name: pa.array(trajectory[:, i].astype(np.float32))
                for i, name in enumerate(TRAJECTORY_COLUMNS)
            }
        ).replace_schema_metadata(metadata)
        final = self.trajectory_path(record.run_id)
        temporary = final.with_name(f".{final.name}.tmp-{os.getpid()}")
        try:
            pq.write_table(
                table,
                temporary,
                compression="zstd",
                compression_level=3,
                use_dictionary=False,
                use_byte_stream_split=True,
            )
            with temporary.open("rb+") as handle:
                os.fsync(handle.fileno())
            os.replace(temporary, final)
        except (OSError, pa.ArrowException) as exc:
            temporary.unlink(missing_ok=True)
            raise StoreError(f"{final}: cannot write the trajectory: {exc}") from None


EXPORT_FORMATS = (".parquet", ".csv")


@contextmanager
def transaction(connection: sqlite3.Connection, failure: str) -> Iterator[None]:
    """One write transaction: BEGIN IMMEDIATE, COMMIT, or ROLLBACK on any exception.

    SQLite rolls back by itself after some errors (a full disk, an I/O error), so the rollback
    runs only while a transaction is still open, and an error of the rollback never replaces
    the error that caused it (it is logged).

    Args:
        connection: An open connection in autocommit mode (``isolation_level=None``).
        failure: What failed, the start of the error message.

    Raises:
        StoreError: ``"<failure>: <plain reason> (SQLite: <error>)"`` when SQLite fails, with
            the error that caused the failure (after the rollback).
    """
    with _sqlite_errors(failure):
        connection.execute("BEGIN IMMEDIATE")
    try:
        yield
        connection.execute("COMMIT")
    except BaseException as exc:
        if connection.in_transaction:
            try:
                connection.execute("ROLLBACK")
            except sqlite3.Error as rollback_error:
                logger.warning("%s; the rollback failed too: %s", failure, rollback_error)
        if isinstance(exc, sqlite3.Error):
            raise StoreError(f"{failure}: {sqlite_reason(exc)}") from None
        raise


def write_frame(frame: pd.DataFrame, out: Path | str) -> None:
    """Write ``frame`` to ``out`` by its suffix (.parquet or .csv), via a temporary name."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in EXPORT_FORMATS:
        raise StoreError(
            f"{out}: unknown export format {out.suffix or '(none)'!r}; "
            f"use one of {', '.join(EXPORT_FORMATS)}"
        )
    if out.is_dir():
        raise StoreError(f"{out}: is a folder; give a file name")
    temporary = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if suffix == ".parquet":
            frame.to_parquet(temporary, index=False, compression="zstd")
        else:
            frame.to_csv(temporary, index=False)
        os.replace(temporary, out)
    except (OSError, pa.ArrowException) as exc:
        temporary.unlink(missing_ok=True)
        raise StoreError(f"{out}: cannot write: {exc}") from None


_CREATING = re.compile(r"\.creating-(\d+)(-wal|-shm|-journal)?")


def _remove_stale_creations(path: Path) -> None:
    """Delete ``.<name>.creating-<pid>`` (and its -wal/-shm/-journal) of processes that died.

    They are what a crash or ``kill -9`` during :meth:`Store.create_or_open` leaves behind.
    """
    prefix = f".{path.name}"
    try:
        entries = [e.name for e in os.scandir(path.parent) if e.name.startswith(prefix)]
    except OSError:
        return
    for name in entries:
        match = _CREATING.fullmatch(name[len(prefix) :])
        if match and not _process_alive(int(match[1])):
            _remove_quietly(path.parent / name)


def _remove_quietly(path: Path) -> None:
    """Remove a file left by an interrupted writer (a read-only folder keeps it)."""
    try:
        path.unlink(missing_ok=True)
    except OSError as exc:
        logger.debug("cannot remove %s: %s", path, exc)
        return
    logger.info("removed %s, left by an interrupted writer", path)


def _footer_names(path: Path, run_id: str) -> bool:
    """Whether the Parquet footer of ``path`` holds the key-value ``run_id`` = ``run_id``.

    A fast positive check (two small reads, no parsing): the footer is Thrift compact
    protocol, where a ``KeyValue {1: key, 2: value}`` of strings is the bytes
    ``18 <varint len> key 18 <varint len> value``. False means "not shown", never "wrong":
    :meth:`Store.trajectory_problem` then asks ``pq.read_schema``.
    """
    value = run_id.encode()
    pattern = b"\x18\x06run_id\x18" + _varint(len(value)) + value
    try:
        with path.open("rb") as handle:
            handle.seek(-8, os.SEEK_END)
            tail = handle.read(8)
            length = int.from_bytes(tail[:4], "little")
            if tail[4:] != b"PAR1" or length <= 0:
                return False
            handle.seek(-8 - length, os.SEEK_END)
            return pattern in handle.read(length)
    except OSError:
        return False


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists but is not ours
        return True
    return True


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _chunks(items: list[str]) -> Iterator[list[str]]:
    for start in range(0, len(items), _CHUNK):
        yield items[start : start + _CHUNK]


def _python_row(row: dict[str, Any]) -> dict[str, Any]:
    """A runs row with flags as bool (None when NULL) and NULL floats as NaN."""
    out = dict(row)
    for name in _BOOL_COLUMNS:
        if out.get(name) is not None:
            out[name] = bool(out[name])
    for name in _FLOAT_COLUMNS:
        if out.get(name) is None:
            out[name] = math.nan
    return out


def _typed_frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    frame = pd.DataFrame(rows, columns=list(RUN_COLUMNS))
    for name in _FLOAT_COLUMNS:
        frame[name] = pd.to_numeric(frame[name], errors="coerce").astype("float64")
    for name in _BOOL_COLUMNS:
        frame[name] = frame[name].astype("boolean")
    frame["good_run"] = frame["good_run"].fillna(False).astype(bool)
    for name in (*_INT_COLUMNS, "sweep_id"):
        frame[name] = frame[name].astype("Int64")
    return frame


__all__ = [
    "APPLICATION_ID",
    "METRIC_COLUMNS",
    "RESERVED_SUFFIXES",
    "RUN_COLUMNS",
    "STATUSES",
    "TRAJECTORY_DIR_KEY",
    "TRAJECTORY_UNITS",
    "RunRecord",
    "Store",
    "WriteLock",
    "expected_schema_version",
    "lock_path",
    "query_sql",
    "sqlite_uri",
    "trajectory_dir",
]
