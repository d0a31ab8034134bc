"""Which score ranked a training table: its ``score_kind`` column (``paper`` or ``robust``).

``cbfsweep dataset --robust``, ``search --all-radii --robust`` and ``build-dataset --robust``
write tables ranked by the robust score (docs/scoring.md); such a table carries a column
``score_kind`` that holds ``robust`` on every row, after the table's other columns, so that a
CSV and a Parquet file say it alike and any tool that keeps the columns keeps it. A table of
the paper's score has no such column (its columns are as they always were); a table without
it is ``paper``. ``train`` reads it and records it in the model's metadata (``score``).
The column is never a feature and is not part of the table's canonical form (the model's
``dataset_sha256``).
"""

from __future__ import annotations

import pandas as pd

from ..exceptions import ConfigError

#: The scores a training table may be ranked by.
TABLE_SCORES = ("paper", "robust")
#: The column that says it (absent: ``paper``).
SCORE_COLUMN = "score_kind"


def table_score(table: pd.DataFrame, source: str = "training table") -> str:
    """The score that ranked ``table``: its :data:`SCORE_COLUMN`'s one value, else ``paper``.

    Raises:
        ConfigError: The column holds another value, or several.
    """
    if SCORE_COLUMN not in table.columns:
        return "paper"
    values = {str(v) for v in table[SCORE_COLUMN].dropna().unique()}
    if len(values) != 1 or not values <= set(TABLE_SCORES) or table[SCORE_COLUMN].isna().any():
        raise ConfigError(
            f"{source}: column {SCORE_COLUMN} must hold one of {', '.join(TABLE_SCORES)} on "
            f"every row, found {sorted(values) or 'no value'}"
        )
    return values.pop()


def with_score(table: pd.DataFrame, score: str) -> pd.DataFrame:
    """``table`` saying ``score``: the :data:`SCORE_COLUMN` last for ``robust``, none for
    ``paper`` (a paper table keeps its columns)."""
    if score not in TABLE_SCORES:
        raise ConfigError(f"score must be one of {', '.join(TABLE_SCORES)}, got {score!r}")
    plain = table.drop(columns=[SCORE_COLUMN], errors="ignore")
    return plain if score == "paper" else plain.assign(**{SCORE_COLUMN: score})


__all__ = ["SCORE_COLUMN", "TABLE_SCORES", "table_score", "with_score"]
