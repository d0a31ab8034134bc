"""The feature values of the scenarios of a scenario family (``scenario_features``, schema 3).

A grid with scenario axes (``[grid.scenario]``, ``docs/grids.md``) sweeps several scenarios;
each one's *features* are the values of its swept fields, by column name (``obstacle_phase``,
``t_move``, ``obstacle1_velocity_x``, ...). They are stored once per scenario and joined to
its runs by ``scenario_hash``: ``cbfsweep runs`` and ``export`` show them as columns after
every column of ``runs``, and ``cbfsweep dataset`` after r_o. A database of schema version 1
or 2, read as it is, has no such table and no features.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import pandas as pd

from ..exceptions import StoreError

FEATURE_TABLE = "scenario_features"


class FeatureStore(Protocol):
    """What reading the features needs of a results database (``Store`` provides it)."""

    def query(self, name: str, params: Mapping[str, Any] | None = None) -> pd.DataFrame: ...


def has_feature_table(store: FeatureStore) -> bool:
    """Whether the database has the ``scenario_features`` table (schema version 3)."""
    return bool(int(store.query("feature_table", {})["n"].iloc[0]))


def feature_frame(store: FeatureStore) -> pd.DataFrame:
    """The feature values by scenario: index ``scenario_hash``, one float column per feature.

    Columns are ordered by their smallest stored ``position`` (the axis order of the grids
    that stored them), then by name; a scenario that lacks a feature has NaN there. Empty
    (no rows, no columns) when the database holds no family.
    """
    empty = pd.DataFrame(index=pd.Index([], name="scenario_hash", dtype=object))
    if not has_feature_table(store):
        return empty
    long = store.query("scenario_features", {})
    if long.empty:
        return empty
    order = long.groupby("name")["position"].min().reset_index().sort_values(["position", "name"])
    wide = long.pivot(index="scenario_hash", columns="name", values="value")
    wide = wide.loc[:, list(order["name"])].astype("float64")
    wide.columns.name = None
    return wide


def feature_names(store: FeatureStore) -> tuple[str, ...]:
    """The feature columns of the database, in :func:`feature_frame`'s order."""
    return tuple(map(str, feature_frame(store).columns))


def with_features(
    runs: pd.DataFrame, features: pd.DataFrame, *, after: str | None = None
) -> pd.DataFrame:
    """``runs`` with the feature columns of its scenarios (NaN where a scenario has none).

    Args:
        runs: Rows with a ``scenario_hash`` column.
        features: :func:`feature_frame`.
        after: Insert the feature columns after this column; None: after every column.

    Returns:
        A new frame, rows in the same order; ``runs`` itself when there are no features.
    """
    if features.columns.empty:
        return runs
    clash = [c for c in features.columns if c in runs.columns]
    if clash:  # a scenario field never has a runs column's name; refuse rather than shadow
        raise StoreError(
            f"feature column(s) {', '.join(clash)} of scenario_features clash with columns of "
            "the runs; the database was not written by cbfsweep"
        )
    joined = features.reindex(runs["scenario_hash"].astype(str).to_numpy())
    joined.index = runs.index
    if after is None:
        return pd.concat([runs, joined], axis=1)
    at = list(runs.columns).index(after) + 1
    columns = [*runs.columns[:at], *joined.columns, *runs.columns[at:]]
    return pd.concat([runs, joined], axis=1).loc[:, columns]


__all__ = [
    "FEATURE_TABLE",
    "FeatureStore",
    "feature_frame",
    "feature_names",
    "has_feature_table",
    "with_features",
]
