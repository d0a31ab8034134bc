"""The SQLite file of a results database: its schema, named queries, checks and transactions.

``sql/schema.sql`` is the single source of truth of the tables; ``sql/queries/<name>.sql`` holds
every named query. A file that is missing, not SQLite, not a cbfsweep database, damaged or of
another schema version is refused here, before anything reads or writes it, each with its own
message; every SQLite error becomes a :class:`StoreError` in plain words.
"""

from __future__ import annotations

import functools
import logging
import os
import re
import sqlite3
import sysconfig
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import quote

from ..exceptions import StoreError
from .files import file_head

logger = logging.getLogger(__name__)


def _sql_dir() -> Path:
    """``sql/`` of the source tree (editable install), else the one a wheel installed."""
    in_tree = Path(__file__).resolve().parents[2] / "sql"
    installed = Path(sysconfig.get_path("data")) / "share" / "cbfsweep" / "sql"
    return in_tree if (in_tree / "schema.sql").is_file() or not installed.is_dir() else installed


SQL_DIR = _sql_dir()

SCHEMA_PATH = SQL_DIR / "schema.sql"

QUERIES_DIR = SQL_DIR / "queries"

APPLICATION_ID = "cbfsweep"

_SQLITE_HEADER = b"SQLite format 3\x00"

#: Endings of the files SQLite keeps beside a database: a database of such a name would be
#: taken for (and overwritten as) another database's file.
RESERVED_SUFFIXES = ("-wal", "-shm", "-journal", ".lock", "-trajectories")


def schema_sql() -> str:
    """The text of ``sql/schema.sql``."""
    try:
        return SCHEMA_PATH.read_text(encoding="utf-8")
    except OSError as exc:
        raise StoreError(f"cannot read the database schema {SCHEMA_PATH}: {exc}") from None


def expected_schema_version() -> str:
    """The ``schema_version`` that ``sql/schema.sql`` writes (applied to a memory database)."""
    return schema_facts()[0]


@functools.cache
def schema_facts() -> tuple[str, tuple[str, ...], dict[str, str]]:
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
def sqlite_errors(what: str) -> Iterator[None]:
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


def sqlite_uri(path: Path | str, **params: str) -> str:
    """The SQLite URI of ``path`` with query ``params`` (``mode="ro"``, ...).

    The absolute path is percent-escaped byte by byte (``%``, ``#``, ``?``, spaces, non-ASCII,
    ...), so any name a filesystem allows opens that file and no other.
    """
    escaped = quote(os.fsencode(Path(path).absolute()), safe="/")
    query = "&".join(f"{key}={value}" for key, value in params.items())
    return f"file:{escaped}?{query}" if query else f"file:{escaped}"


def real_path(path: Path | str) -> Path:
    """The database file itself: ``path`` with its symbolic links resolved (its own and its
    folders'), so that every name of one database shares one write lock and one trajectory
    folder; ``path`` as given when no link is involved (or a loop of links, which opens fail)."""
    given = Path(path)
    try:
        resolved = given.resolve()
    except (OSError, RuntimeError):
        return given
    return given if resolved == Path(os.path.abspath(given)) else resolved


def check_file(path: Path) -> None:
    """Refuse (without opening it in SQLite) anything that is not an SQLite database file."""
    if not path.exists():
        raise StoreError(
            f"{path}: no such database (cbfsweep run {{db}} {path} creates one)",
            field="db",
            value=path,
        )
    header = file_head(path, len(_SQLITE_HEADER), error=StoreError, missing="not a file")
    if header != _SQLITE_HEADER:
        raise StoreError(f"{path}: not an SQLite database, so not a cbfsweep results database")


#: Older schema versions this cbfsweep upgrades (``sql/migrations/<v>_to_<v+1>.sql``) when it
#: opens them for writing, and reads as they are.
MIGRATIONS = ("1", "2", "3", "4")

_CREATES = re.compile(r"^\s*CREATE\s+(?:TABLE|INDEX)\s+(\w+)", re.IGNORECASE | re.MULTILINE)


@functools.cache
def added_since(version: str) -> frozenset[str]:
    """The tables and indexes the migrations from ``version`` on create: what a database of
    that version, read as it is, lacks (read from ``sql/migrations/``, the one owner)."""
    names: set[str] = set()
    current = version
    while current in MIGRATIONS:
        script = SQL_DIR / "migrations" / f"{current}_to_{int(current) + 1}.sql"
        try:
            names.update(_CREATES.findall(script.read_text(encoding="utf-8")))
        except OSError as exc:
            raise StoreError(f"cannot read the migration {script}: {exc}") from None
        current = str(int(current) + 1)
    return frozenset(names)


def migrate(connection: sqlite3.Connection, path: Path, version: str) -> str:
    """Upgrade a database of schema ``version`` inside the caller's open transaction; the
    version it now has.

    The store runs it inside the transaction of a writer's first write
    (:meth:`Store.writing`), so the upgrade commits with that write or not at all: a command
    refused before it writes, or whose first write fails, leaves an older database as it was.
    """
    if not connection.in_transaction:
        raise StoreError(f"{path}: an upgrade must run inside a write transaction")
    current = version
    while current in MIGRATIONS:
        target = str(int(current) + 1)
        script = SQL_DIR / "migrations" / f"{current}_to_{target}.sql"
        try:
            text = script.read_text(encoding="utf-8")
        except OSError as exc:
            raise StoreError(f"cannot read the migration {script}: {exc}") from None
        with sqlite_errors(f"{path}: upgrading from schema version {current} failed"):
            for statement in _statements(text):
                connection.execute(statement)
        logger.info("%s: upgrading from schema version %s to %s", path, current, target)
        current = target
    return current


def _statements(script: str) -> list[str]:
    """The SQL statements of a migration script, one by one (``execute`` takes one; an
    ``executescript`` would commit the transaction it must stay in)."""
    statements, pending = [], ""
    for line in script.splitlines(keepends=True):
        pending += line
        if sqlite3.complete_statement(pending):
            statements.append(pending.strip())
            pending = ""
    if pending.strip() and not all(
        part.strip().startswith("--") or not part.strip() for part in pending.splitlines()
    ):
        raise StoreError(f"a migration ends in an incomplete statement: {pending.strip()[:80]}")
    return statements


def check_database(connection: sqlite3.Connection, path: Path) -> dict[str, str]:
    """Refuse a foreign, other-version, damaged or incomplete database; its ``meta`` rows.

    A database of an older schema version in :data:`MIGRATIONS` is read as it is (a writer
    upgrades it at its first write, :func:`migrate`).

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
        raise refusal(path, exc) from None
    if rows.get("application_id") != APPLICATION_ID:
        raise StoreError(
            f"{path}: an SQLite database but not a cbfsweep results database "
            f"(meta application_id {rows.get('application_id')!r}, expected {APPLICATION_ID!r})"
        )
    expected, objects, _ = schema_facts()
    version = rows.get("schema_version")
    not_yet: frozenset[str] = frozenset()
    if version in MIGRATIONS and version != expected:
        # read as it is (a writer upgrades it at its first write, Store.writing): the
        # columns it lacks read as NULL, the tables as empty
        not_yet = added_since(str(version))
    elif version != expected:
        raise StoreError(
            f"{path}: cbfsweep database of schema version {rows.get('schema_version')}, but this "
            f"cbfsweep reads version {expected}; use a new {{db}} file or the cbfsweep that wrote "
            "it",
            field="db",
            value=path,
        )
    try:
        problems = [r for (r,) in connection.execute("PRAGMA quick_check").fetchall()]
        present = {n for (n,) in connection.execute("SELECT name FROM sqlite_master")}
    except sqlite3.DatabaseError as exc:
        raise refusal(path, exc) from None
    if problems != ["ok"]:
        raise StoreError(f"{path}: {DAMAGED} (PRAGMA quick_check: {problems[0]})")
    missing = [n for n in objects if n not in present and n not in not_yet]
    if missing:
        raise StoreError(f"{path}: {DAMAGED} (missing from the schema: {', '.join(missing)})")
    return rows


DAMAGED = "the database file is damaged; restore it from a copy or sweep into a new database"


def refusal(path: Path, exc: sqlite3.Error) -> StoreError:
    """The error of a database that cannot be opened or checked, by what SQLite reports."""
    name = getattr(exc, "sqlite_errorname", None) or ""
    if name.startswith(("SQLITE_CORRUPT", "SQLITE_NOTADB")):
        return StoreError(f"{path}: {DAMAGED} (SQLite: {exc})")
    return StoreError(f"{path}: cannot read the database: {sqlite_reason(exc)}")


def check_writable(path: Path) -> None:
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


def connect_read_only(path: Path, uri: str) -> sqlite3.Connection:
    try:
        return sqlite3.connect(uri, uri=True, isolation_level=None, timeout=30.0)
    except sqlite3.Error as exc:
        raise refusal(path, exc) from None


def connect_immutable(path: Path) -> sqlite3.Connection:
    """A read-only folder: SQLite cannot make the ``-shm`` WAL index. Reading the file as
    immutable is exact unless a ``-wal`` file holds changes not yet folded into it."""
    wal = Path(f"{path}-wal")
    if wal.exists() and wal.stat().st_size > 0:
        raise StoreError(
            f"{path}: {wal.name} holds changes not yet in the database file, and SQLite cannot "
            "read them in this read-only folder; open the database once where it is writable"
        )
    logger.debug("%s: read-only folder, reading the file as immutable", path)
    connection = connect_read_only(path, sqlite_uri(path, mode="ro", immutable="1"))
    connection.execute("PRAGMA query_only = ON")
    return connection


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
    with sqlite_errors(failure):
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


__all__ = [
    "APPLICATION_ID",
    "DAMAGED",
    "MIGRATIONS",
    "QUERIES_DIR",
    "RESERVED_SUFFIXES",
    "SCHEMA_PATH",
    "SQL_DIR",
    "added_since",
    "expected_schema_version",
    "migrate",
    "query_sql",
    "real_path",
    "schema_sql",
    "sqlite_errors",
    "sqlite_reason",
    "sqlite_uri",
    "transaction",
]
