"""The inputs and outputs of a gain model: r_o first, then a family table's feature columns.

A single-scenario table has the one feature r_o [m] (the paper's network); a table of a
scenario family (``dataset`` of a grid with scenario axes) also has every feature column:
scenario fields such as ``obstacle_phase`` or ``t_move`` [s] (:func:`table_features`). The
targets are κ1 [1/s²] and κ2 [1/s].
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..exceptions import ConfigError
from .dataset import feature_columns, validate_dataset

Array = npt.NDArray[np.float64]

#: The feature every model has, first: the obstacle radius [m] (given as ``--r-o``, not a
#: scenario field).
RADIUS_FEATURE = "r_o"
#: The features of a model trained on a single-scenario table (the paper's network).
FEATURES = (RADIUS_FEATURE,)
TARGETS = ("k1", "k2")


def training_rows(
    table: pd.DataFrame, kind: str, features: Sequence[str] = FEATURES
) -> tuple[Array, Array]:
    """(X, y) a model of ``kind`` is fitted on: every row, or for ``interp`` the rank-1 rows of
    each training point (each distinct combination of ``features``)."""
    if kind == "interp":
        best = table.groupby(list(features))["rank"].transform("min")
        table = table[table["rank"] == best]
    X = table[list(features)].to_numpy(float)
    y = table[list(TARGETS)].to_numpy(float)
    return X, y


def table_features(table: pd.DataFrame) -> tuple[str, ...]:
    """The features of a training table: r_o, then its feature columns in order.

    Which columns are features is :func:`cbfsweep.pipeline.dataset.feature_columns`' rule (a
    family table: every column but ``r_o, k1, k2, score, rank, scenario_hash``); a
    single-scenario table has the features ``("r_o",)``.
    """
    return (RADIUS_FEATURE, *feature_columns(table))


def feature_table(table: pd.DataFrame, features: Sequence[str] | None = None) -> pd.DataFrame:
    """The canonical form of a training table (:func:`validate_dataset`) with its features.

    A family table keeps its feature columns and ``scenario_hash``, sorted by the features,
    then scenario_hash, r_o and rank; a single-scenario table is ``r_o, k1, k2, score, rank``.

    Raises:
        ConfigError: A bad table, or a column of ``features`` it does not have.
    """
    canonical = validate_dataset(table)
    features = tuple(features) if features is not None else table_features(table)
    missing = [name for name in features if name not in canonical.columns]
    if missing:
        raise ConfigError(
            f"training table: no column for the feature(s) {', '.join(missing)}; "
            f"it has {', '.join(map(str, table.columns))}"
        )
    return canonical


__all__ = [
    "FEATURES",
    "RADIUS_FEATURE",
    "TARGETS",
    "feature_table",
    "table_features",
    "training_rows",
]
