"""The optional inputs of a report, read and checked before anything is written.

``cbfsweep report`` takes files other commands wrote: gain models (``cbfsweep train``), the
JSON of ``cbfsweep validate --json`` (or a CSV of its rows), and the table and plot of
``cbfsweep compare-search``. Each is refused with a :class:`ConfigError` (or
:class:`ModelError`) that names the file and what was expected when it is not what its
command writes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..exceptions import ConfigError
from ..pipeline.surrogate import GainModel
from ..results.files import file_head
from ..results.json_files import read_json_file

SEARCH_COLUMNS = ("r_o", "strategy", "simulations", "regret")
#: Columns every validation table has (``cbfsweep validate --json``: one object per radius).
VALIDATION_KEYS = ("r_o", "k1", "k2")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _read_csv(path: Path, what: str) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except Exception as exc:  # pandas raises many types (decode, parser, empty) for a bad file
        raise ConfigError(f"{path}: not a readable {what} CSV ({type(exc).__name__})") from None


def _numeric(table: pd.DataFrame, columns: Sequence[str], path: Path, what: str) -> None:
    for column in columns:
        values = pd.to_numeric(table[column], errors="coerce")
        if values.isna().any() or not np.isfinite(values.to_numpy(float)).all():
            raise ConfigError(f"{path}: column {column} of the {what} must hold finite numbers")
        table[column] = values.astype(float)


def _require_rows(
    table: pd.DataFrame, columns: Sequence[str], refusal: str, missing_word: str, expected: str
) -> None:
    """A :class:`ConfigError` ``"<refusal>: <missing_word> <columns> (<expected>)"`` (or
    ``"<refusal>: no rows (<expected>)"``) unless ``table`` has rows and every column."""
    missing = [c for c in columns if c not in table.columns]
    if missing or table.empty:
        raise ConfigError(
            f"{refusal}: "
            + (f"{missing_word} {', '.join(missing)}" if missing else "no rows")
            + f" ({expected})"
        )


def read_search_table(path: Path) -> pd.DataFrame:
    """The ``search_compare.csv`` of ``cbfsweep compare-search`` (one row per r_o, strategy, seed).

    Raises:
        ConfigError: Missing, unreadable, without rows or without the columns
            :data:`SEARCH_COLUMNS`, or with non-numeric r_o or simulations.
    """
    what = "compare-search table"
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    table = _read_csv(path, what)
    _require_rows(
        table,
        SEARCH_COLUMNS,
        f"{path}: not the search_compare.csv of cbfsweep compare-search",
        "no column(s)",
        f"expected at least {', '.join(SEARCH_COLUMNS)}",
    )
    _numeric(table, ("r_o", "simulations"), path, what)
    table["regret"] = pd.to_numeric(table["regret"], errors="coerce")  # NaN: no good grid run
    return table


def read_validation_table(path: Path) -> pd.DataFrame:
    """The JSON of ``cbfsweep validate --json`` (or a CSV of its rows), one row per radius.

    Raises:
        ConfigError: Missing or unreadable, malformed JSON, no rows, or rows without
            :data:`VALIDATION_KEYS` as finite numbers.
    """
    what = "validation table"
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    if path.suffix.lower() == ".json":
        data = read_json_file(path)
        rows = data.get("radii") if isinstance(data, dict) else data
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise ConfigError(
                f"{path}: not the JSON of cbfsweep validate --json (an object whose 'radii' is "
                "a list of objects)"
            )
        table = pd.json_normalize(rows)
    else:
        table = _read_csv(path, what)
    _require_rows(
        table,
        VALIDATION_KEYS,
        f"{path}: not a validation table of cbfsweep validate",
        "no",
        f"each radius needs {', '.join(VALIDATION_KEYS)}",
    )
    _numeric(table, VALIDATION_KEYS, path, what)
    return table


def check_png(path: Path) -> Path:
    """``path`` if it is a PNG file (by its signature), else a :class:`ConfigError`."""
    head = file_head(path, len(_PNG_SIGNATURE), error=ConfigError, missing="no such file")
    if head != _PNG_SIGNATURE:
        raise ConfigError(f"{path}: not a PNG image (the plot of cbfsweep compare-search)")
    return path


@dataclass(frozen=True)
class ReportInputs:
    """The optional inputs of a report, read and checked before anything is written.

    Attributes:
        models: The gain models (file, model); the first one is the paper's Figure 3.
        validation: Rows of ``cbfsweep validate --json``.
        search: Per-search rows of ``cbfsweep compare-search``.
        search_plot: Its PNG plot.
    """

    models: tuple[tuple[Path, GainModel], ...] = ()
    validation: pd.DataFrame | None = None
    search: pd.DataFrame | None = None
    search_plot: Path | None = None


def read_inputs(
    model: Path | Sequence[Path] | None = None,
    validation: Path | None = None,
    search: Path | None = None,
    search_plot: Path | None = None,
) -> ReportInputs:
    """Read and check every optional input of a report.

    Raises:
        ConfigError: A table or plot that is not what its command writes.
        ModelError: A model file that is not a cbfsweep gain model.
    """
    paths = [] if model is None else [model] if isinstance(model, (str, Path)) else list(model)
    models = tuple((Path(path), GainModel.load(path)) for path in paths)
    return ReportInputs(
        models=models,
        validation=None if validation is None else read_validation_table(validation),
        search=None if search is None else read_search_table(search),
        search_plot=None if search_plot is None else check_png(search_plot),
    )
