"""A database of an older schema version, read as it is: the current tables' shape over it.

A reader does not upgrade a database (only a writer's first write does, docs/results.md), yet
every named query is written against ``sql/schema.sql``. So a connection to an older database
(a reader's, and a writer's until its first write) gets, for each current table that the file
lacks or holds with fewer columns, a TEMP view of the same name: SQLite looks names up in
``temp`` before ``main``, so the queries read the view. A column the file lacks reads as its
``DEFAULT`` in the schema (what the upgrade writes into existing rows), else NULL; a table the
file lacks reads as empty. The views live in the connection's memory only: the file is not
touched. A writer drops them in the transaction of its upgrade (:func:`drop_views`).
"""

from __future__ import annotations

import sqlite3

from .database import schema_sql


def _quoted(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _current_tables() -> dict[str, list[tuple[str, str | None]]]:
    """Each table of ``sql/schema.sql``: its columns in order, with their DEFAULT (SQL text)."""
    memory = sqlite3.connect(":memory:")
    try:
        memory.executescript(schema_sql())
        names = [
            name
            for (name,) in memory.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table' "
                "AND name NOT LIKE 'sqlite_%' ORDER BY name"
            )
        ]
        info = {
            name: memory.execute(f"PRAGMA table_info({_quoted(name)})").fetchall() for name in names
        }
        return {name: [(row[1], row[4]) for row in rows] for name, rows in info.items()}
    finally:
        memory.close()


def show_current_schema(connection: sqlite3.Connection) -> list[str]:
    """Create the TEMP views that give ``connection``'s older database the current tables'
    columns; returns the names of the tables they stand for (none for a current database).

    The connection must accept TEMP objects (call it before ``PRAGMA query_only = ON``).
    """
    shown = []
    for table, columns in _current_tables().items():
        present = {
            row[1] for row in connection.execute(f"PRAGMA main.table_info({_quoted(table)})")
        }
        if present and all(name in present for name, _ in columns):
            continue
        select = ", ".join(
            f"main.{_quoted(table)}.{_quoted(name)}" if name in present
            else f"{default if default is not None else 'NULL'} AS {_quoted(name)}"
            for name, default in columns
        )  # fmt: skip
        source = f" FROM main.{_quoted(table)}" if present else " WHERE 0"
        connection.execute(f"CREATE TEMP VIEW {_quoted(table)} AS SELECT {select}{source}")
        shown.append(table)
    return shown


def drop_views(connection: sqlite3.Connection, views: list[str]) -> None:
    """Drop the TEMP views of :func:`show_current_schema` (a writer's, before its upgrade:
    the migration changes the real tables, and names must reach them again). Inside a
    transaction, a rollback restores the views."""
    for table in views:
        connection.execute(f"DROP VIEW temp.{_quoted(table)}")


__all__ = ["drop_views", "show_current_schema"]
