"""What the outputs of several commands share: compact tables, counted nouns, JSON records.

Also the check of an option that takes one of a few names (:func:`choice`).
"""

from __future__ import annotations

from typing import Any

import pandas as pd
from rich import box
from rich.markup import escape
from rich.table import Table

from ..exceptions import ConfigError


def choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    """``value`` when it is one of ``choices``; else a :class:`ConfigError` naming ``name``."""
    if value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
    return value


def compact_table(*columns: str, title: str | None = None) -> Table:
    """A compact table with right-aligned, unwrapped columns (headers are plain text)."""
    table = Table(
        box=box.SIMPLE_HEAD, pad_edge=False, padding=(0, 1, 0, 0), header_style="bold", title=title
    )
    for column in columns:
        table.add_column(escape(column), justify="right", no_wrap=True)
    return table


def count_noun(n: int, noun: str, plural: str | None = None) -> str:
    """``1 radius``, ``2 radii``, ``0 rows``: ``n`` and the noun in its number."""
    return f"{n} {noun if n == 1 else (plural or noun + 's')}"


def records(frame: pd.DataFrame) -> list[dict[str, Any]]:
    """The rows of ``frame`` as dicts of plain Python values (numpy scalars unwrapped)."""
    return [
        {str(k): (v.item() if hasattr(v, "item") else v) for k, v in row.items()}
        for row in frame.to_dict(orient="records")
    ]
