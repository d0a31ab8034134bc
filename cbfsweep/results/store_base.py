"""What every part of :class:`~cbfsweep.results.store.Store` builds on: an open results
database's connection, its named queries, its write transactions and its write lock.

:class:`StoreBase` holds the connection; :class:`~cbfsweep.results.store_reads.StoreReads` and
:class:`~cbfsweep.results.store_writes.StoreWrites` add the reads and the writes on top of it,
and :class:`~cbfsweep.results.store.Store` the ways to open or create a database.
"""

from __future__ import annotations

import functools
import logging
import re
import sqlite3
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Self

import pandas as pd

from ..exceptions import StoreError
from .database import (
    expected_schema_version,
    migrate,
    query_sql,
    sqlite_errors,
    transaction,
)
from .older_schema import drop_views
from .trajectories import trajectory_folder
from .write_lock import WriteLock

logger = logging.getLogger(__name__)


@functools.cache
def sql_text(name: str) -> str:
    """The text of the named query ``sql/queries/<name>.sql`` (read once per process)."""
    return query_sql(name)


_QUERY_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")

_CHUNK = 500


def now_utc() -> str:
    """The current time as ISO 8601 UTC, to the millisecond."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def chunks(items: list[str]) -> Iterator[list[str]]:
    """``items`` in pieces of at most 500 (one lookup query each)."""
    for start in range(0, len(items), _CHUNK):
        yield items[start : start + _CHUNK]


class StoreBase:
    """An open results database's connection, named queries and write transactions (the
    arguments and attributes of :class:`~cbfsweep.results.store.Store`)."""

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
            with sqlite_errors(f"{path}: reading meta failed"):
                meta = dict(connection.execute(sql_text("meta")).fetchall())
        self.trajectory_dir = trajectory_folder(path, meta)
        self.schema_version = str(meta.get("schema_version"))
        #: TEMP views that give an older database the current tables' columns until the
        #: first write upgrades it (:mod:`.older_schema`).
        self._views: list[str] = []

    def close(self) -> None:
        """Close the connection (a WAL checkpoint folds the log into the file), then release
        the write lock."""
        try:
            with sqlite_errors(f"{self.path}: closing failed"):
                self.connection.close()
        finally:
            if self._lock is not None:
                self._lock.release()
                self._lock = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _require_writable(self) -> None:
        if self.read_only:
            raise StoreError(f"{self.path}: opened read-only; Store.open(path) to write")

    # -- queries ---------------------------------------------------------------------------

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
        with sqlite_errors(f"{self.path}: query {name} failed"):
            cursor = self.connection.execute(sql, params)
            rows = cursor.fetchall()
        names = [d[0] for d in cursor.description]
        return [dict(zip(names, row, strict=True)) for row in rows]

    @contextmanager
    def writing(self, failure: str) -> Iterator[None]:
        """One write transaction (:func:`cbfsweep.results.database.transaction`); in the first
        one of a database of an older schema version, its upgrade first (:func:`migrate`), so
        the upgrade commits with that write or not at all: a command refused before it
        writes (or inside this block) leaves the file as it was."""
        self._require_writable()
        old = self.schema_version
        try:
            with transaction(self.connection, failure):
                if old != expected_schema_version():
                    drop_views(self.connection, self._views)  # a rollback restores them
                    self.schema_version = migrate(self.connection, self.path, old)
                yield
        except BaseException:
            self.schema_version = old  # rolled back with the write
            raise
        if old != expected_schema_version():
            self._views = []

    def _write(self, sql: str, rows: Sequence[Mapping[str, Any]] | Sequence[Sequence[Any]]) -> int:
        """Run ``sql`` for each row in one transaction; the number of rows changed."""
        with self.writing(f"{self.path}: write failed"):
            before = self.connection.total_changes
            self.connection.executemany(sql, rows)
            return self.connection.total_changes - before
