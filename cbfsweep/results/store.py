"""The results database: one SQLite file plus a folder of per-run Parquet trajectories.

``results/paper.sqlite`` holds the tables of ``sql/schema.sql`` (the single source of truth);
``results/paper.sqlite-trajectories/<run_id>.parquet`` holds each run's trajectory (a database
made before the folder was named in ``meta``: ``results/paper.parquet/``). :class:`Store` is the
one owner of the results: every query and every write goes through it. This module opens and
creates databases; the class's reads are :mod:`cbfsweep.results.store_reads`'s, its writes
:mod:`cbfsweep.results.store_writes`'s and its connection :mod:`cbfsweep.results.store_base`'s.
It is built from the modules below it: :mod:`cbfsweep.results.database` (the SQLite file:
schema, checks, transactions), :mod:`cbfsweep.results.write_lock`,
:mod:`cbfsweep.results.trajectories`, :mod:`cbfsweep.results.records` and
:mod:`cbfsweep.results.files`. Layout, columns, units, writers, readers and resume semantics:
``docs/results.md``.

Invariants:
- a row in ``runs`` always has its trajectory file (except status ``failed``, which has
  none): the file is written under a temporary name, synced and renamed before the row's
  transaction commits; a file deleted, damaged or copied over later is detected (its bytes
  against the SHA-256 stored with its run; for a run stored before schema version 4, the run
  its Parquet metadata names), never served, and its run is simulated again by the next sweep;
- a run_id is stored at most once: runs are shared across sweeps; a stored row is replaced
  only by the retry of a ``failed`` run or the re-simulation of a run whose file was bad;
- a file that is missing, not SQLite, not a cbfsweep database, damaged or of another schema
  version is refused with :class:`StoreError` and never modified;
- one writer at a time (:class:`WriteLock`); readers take no lock.
"""

from __future__ import annotations

import logging
import os
import sqlite3
from pathlib import Path

from ..core.metrics import TRAJECTORY_COLUMNS, TRAJECTORY_UNITS
from ..exceptions import StoreError
from .database import (
    APPLICATION_ID,
    RESERVED_SUFFIXES,
    check_database,
    check_file,
    check_writable,
    connect_immutable,
    connect_read_only,
    expected_schema_version,
    query_sql,
    real_path,
    refusal,
    schema_facts,
    sqlite_errors,
    sqlite_reason,
    sqlite_uri,
    transaction,
)
from .files import EXPORT_FORMATS, remove_quietly, write_frame
from .new_database import check_new_name, create_database, remove_stale_creations
from .older_schema import show_current_schema
from .records import METRIC_COLUMNS, RUN_COLUMNS, STATUSES, RunRecord
from .store_base import now_utc, sql_text
from .store_reads import RERUN_HINT
from .store_writes import StoreWrites
from .trajectories import TRAJECTORY_DIR_KEY, remove_stale_temporaries, trajectory_folder
from .write_lock import WriteLock, lock_path

logger = logging.getLogger(__name__)


def trajectory_dir(db_path: Path | str) -> Path:
    """The Parquet folder of a database, as :attr:`Store.trajectory_dir` finds it.

    ``x/paper.sqlite`` -> ``x/paper.sqlite-trajectories`` for a database that names it in
    ``meta`` (every database made by this version) and for a path with no database yet;
    ``x/paper.parquet`` for one made by an earlier version (no ``meta`` row).
    """
    path = real_path(db_path)
    if path.is_file():
        try:
            with Store.open(path, read_only=True) as store:
                return store.trajectory_dir
        except StoreError:
            pass  # not a cbfsweep database: it has no folder; name the one it would get
    return trajectory_folder(path, schema_facts()[2])


class Store(StoreWrites):
    """An open results database. Use :meth:`open` or :meth:`create_or_open`, then ``close``.

    Its reads are :class:`~cbfsweep.results.store_reads.StoreReads`'s, its writes
    :class:`~cbfsweep.results.store_writes.StoreWrites`'s, its connection and transactions
    :class:`~cbfsweep.results.store_base.StoreBase`'s; this class opens and creates databases.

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
        path = real_path(path)
        check_file(path)
        if read_only:
            return cls._open_read_only(path)
        check_writable(path)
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
            meta = check_database(connection, path)  # an older schema: upgraded at 1st write
            with sqlite_errors(f"{path}: cannot open for writing"):
                connection.executescript(sql_text("writer_settings"))
                # Reads before the first write see the current tables' columns, as a reader's.
                older = str(meta.get("schema_version")) != expected_schema_version()
                views = show_current_schema(connection) if older else []
            store = cls(path, connection, meta=meta, lock=lock)
            store._views = views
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
        connection = connect_read_only(path, sqlite_uri(path, mode=mode))
        try:
            connection.execute(sql_text("query_only_on"))
            try:
                connection.execute(sql_text("schema_probe")).fetchone()
            except sqlite3.Error as exc:  # a damaged file raises DatabaseError, not Operational
                if getattr(exc, "sqlite_errorname", "") != "SQLITE_CANTOPEN":
                    raise refusal(path, exc) from None
                connection.close()
                connection = connect_immutable(path)
            meta = check_database(connection, path)
            if str(meta.get("schema_version")) != expected_schema_version():
                # Read as it is: the current tables' columns over the older file, in memory.
                connection.execute(sql_text("query_only_off"))
                show_current_schema(connection)
                connection.execute(sql_text("query_only_on"))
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
        path = real_path(path)
        if path.exists():
            return cls.open(path)
        check_new_name(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"{path}: cannot create its folder: {exc.strerror}") from None
        check_writable(path)
        lock = WriteLock.acquire(path)
        created = False
        try:
            remove_stale_creations(path)
            if not path.exists():
                created = create_database(path)
            return cls._open_for_writing(path, lock)
        except BaseException:
            if created:  # its first open failed (a full disk): no database rather than one
                for name in (path, *(Path(f"{path}{s}") for s in ("-wal", "-shm", "-journal"))):
                    remove_quietly(name, quiet=True)
            lock.release(refused=True)
            raise

    def _remove_stale_temporaries(self) -> None:
        """Delete trajectory files half-written by a process that no longer runs."""
        remove_stale_temporaries(self.trajectory_dir)


__all__ = [
    "APPLICATION_ID",
    "EXPORT_FORMATS",
    "METRIC_COLUMNS",
    "RERUN_HINT",
    "RESERVED_SUFFIXES",
    "RUN_COLUMNS",
    "STATUSES",
    "TRAJECTORY_COLUMNS",
    "TRAJECTORY_DIR_KEY",
    "TRAJECTORY_UNITS",
    "RunRecord",
    "Store",
    "WriteLock",
    "expected_schema_version",
    "lock_path",
    "now_utc",
    "query_sql",
    "sqlite_reason",
    "sqlite_uri",
    "trajectory_dir",
    "transaction",
    "write_frame",
]
