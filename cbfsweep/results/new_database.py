"""A new results database, built whole or not at all: its name checked, its schema written
under a temporary name and linked into place, and what a crashed creation left removed.

:meth:`cbfsweep.results.store.Store.create_or_open` calls these under the database's write lock.
"""

from __future__ import annotations

import logging
import os
import re
import sqlite3
from pathlib import Path

from ..exceptions import StoreError
from .database import (
    RESERVED_SUFFIXES,
    check_database,
    query_sql,
    schema_sql,
    sqlite_reason,
    sqlite_uri,
)
from .files import fsync_dir, process_alive, remove_quietly

logger = logging.getLogger(__name__)

#: The temporary name of a database being created: ``.<name>.creating-<pid>`` (and the files
#: SQLite keeps beside it).
CREATING = re.compile(r"\.creating-(\d+)(-wal|-shm|-journal)?")


def remove_stale_creations(path: Path) -> None:
    """Delete ``.<name>.creating-<pid>`` (and its -wal/-shm/-journal) of processes that died.

    They are what a crash or ``kill -9`` during :meth:`Store.create_or_open` leaves behind.
    """
    prefix = f".{path.name}"
    try:
        entries = [e.name for e in os.scandir(path.parent) if e.name.startswith(prefix)]
    except OSError:
        return
    for name in entries:
        match = CREATING.fullmatch(name[len(prefix) :])
        if match and not process_alive(int(match[1])):
            remove_quietly(path.parent / name)


def check_new_name(path: Path) -> None:
    """Refuse to create a database whose name is that of another database's own file."""
    if path.name.startswith(".") and CREATING.search(path.name):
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


def create_database(path: Path) -> bool:
    """Build a new database at ``path``, whole or not at all; whether this call made it.

    The schema is written to ``.<name>.creating-<pid>`` beside ``path`` in SQLite's rollback
    journal mode (so at COMMIT every page is in the file itself, nothing waits in a ``-wal``
    for a checkpoint that a full disk could fail), checked (``PRAGMA quick_check`` and
    :func:`check_database`), fsynced, and hard-linked to ``path`` (a link never replaces a
    database someone created meanwhile), and the folder fsynced. The temporary file and its
    ``-journal``/``-wal``/``-shm`` are removed whether it succeeds or fails; on failure
    nothing is under ``path``. The first writer turns on WAL.

    Raises:
        StoreError: ``"<path>: cannot create the database: <reason>"``.
    """
    temporary = path.with_name(f".{path.name}.creating-{os.getpid()}")
    leftovers = (temporary, *(Path(f"{temporary}{s}") for s in ("-journal", "-wal", "-shm")))
    for leftover in leftovers:
        remove_quietly(leftover, quiet=True)
    try:
        connection = sqlite3.connect(
            sqlite_uri(temporary, mode="rwc"), uri=True, isolation_level=None
        )
        try:
            connection.executescript(query_sql("creation_settings"))
            connection.executescript(f"BEGIN;\n{schema_sql()}\nCOMMIT;")
            try:
                check_database(connection, path)
            except StoreError as exc:
                raise StoreError(f"{path}: cannot create the database: {exc}") from None
        finally:
            connection.close()
        with temporary.open("rb+") as handle:
            os.fsync(handle.fileno())
        try:
            os.link(temporary, path)
        except FileExistsError:
            return False
        fsync_dir(path.parent)
        logger.info("created %s", path)
        return True
    except (sqlite3.Error, OSError) as exc:
        reason = sqlite_reason(exc) if isinstance(exc, sqlite3.Error) else exc.strerror or exc
        raise StoreError(f"{path}: cannot create the database: {reason}") from None
    finally:
        for leftover in leftovers:
            remove_quietly(leftover, quiet=True)


__all__ = ["CREATING", "check_new_name", "create_database", "remove_stale_creations"]
