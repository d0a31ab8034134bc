"""The training table of the gain-prediction model: the paper's Table 1.

For every obstacle radius r_o, the ``k`` best good runs by score, with the columns
``r_o, k1, k2, score, rank`` (rank 1 = best). The ranking is
:func:`cbfsweep.results.score.ranked_runs`
of the grid runs: score descending, ties broken by the smaller κ1, then the smaller κ2, then
run_id, so the table never depends on the order runs were inserted.

A database that holds a scenario family (a grid with scenario axes, ``docs/grids.md``) gives
the *family table*: the top k of every (scenario point, r_o), with the point's feature columns
after ``r_o``, then ``scenario_hash`` (``docs/scoring.md``).
"""

from __future__ import annotations

import hashlib
import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..core.config import Scenario, load_scenario
from ..core.config import scenario_hash as hash_of_scenario
from ..exceptions import ConfigError, StoreError
from ..results.features import feature_frame
from ..results.files import write_atomically
from ..results.robust import stored_robust_scores
from ..results.score import ResultsStore, grid_gain_range, ranked_runs
from .table_score import SCORE_COLUMN, table_score, with_score

if TYPE_CHECKING:
    from ..results.store import Store

logger = logging.getLogger(__name__)

#: Columns of the training table, in order.
DATASET_COLUMNS = ("r_o", "k1", "k2", "score", "rank")
#: Columns of a family table that are not features: every other column is a feature, but
#: ``score_kind`` (which score ranked the table, :mod:`~cbfsweep.pipeline.table_score`).
FAMILY_FIXED_COLUMNS = ("r_o", "k1", "k2", "score", "rank", "scenario_hash")
#: File formats the table can be written to and read from, by suffix.
FORMATS = (".csv", ".parquet")
#: Largest magnitude of any number of a training table: far beyond any radius [m], gain or
#: score, and small enough that the models' scalings and squares stay finite.
MAX_TABLE_MAGNITUDE = 1e12


def is_family_table(table: pd.DataFrame) -> bool:
    """Whether a training table is a family table (it has a ``scenario_hash`` column)."""
    return "scenario_hash" in table.columns


def feature_columns(table: pd.DataFrame) -> tuple[str, ...]:
    """The feature columns of a training table, in order: every column of a family table
    other than :data:`FAMILY_FIXED_COLUMNS` and ``score_kind``; none in a single-scenario
    table."""
    if not is_family_table(table):
        return ()
    return tuple(str(c) for c in table.columns if c not in (*FAMILY_FIXED_COLUMNS, SCORE_COLUMN))


def top_k(store: ResultsStore, k: int = 5, scenario_hash: str | None = None) -> pd.DataFrame:
    """The training table of a scored database.

    Args:
        store: A results database on which ``cbfsweep score`` has been run.
        k: Number of runs kept per r_o (fewer where fewer runs were good).
        scenario_hash: The scenario to export; needed only when the database holds several.

    Returns:
        Columns ``r_o, k1, k2, score, rank``, sorted by r_o then rank. When the database holds
        a family and no ``scenario_hash`` is given: the family table (:func:`family_table`).

    Raises:
        ConfigError: ``k`` < 1, or the database holds several scenarios, no family, and none
            was chosen.
        StoreError: The database has no scores, or no good run of the chosen scenario.
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ConfigError(f"top-k must be a positive integer, got {k!r}")
    scored = store.query("score_count", {}).iloc[0]
    if int(scored["scored"]) == 0:
        raise StoreError("the database has no scores; run `cbfsweep score` on it first")
    if int(scored["stale"]) > 0:
        logger.warning(
            "%d runs have no score (added after the last `cbfsweep score`); they are left out",
            int(scored["stale"]),
        )
    frame = ranked_runs(store, rank_max=k, scenario_hash=scenario_hash)
    if scenario_hash is None:
        features = feature_frame(store)
        if not features.columns.empty:
            return family_table(frame, features)
    hashes = sorted(frame["scenario_hash"].unique())
    if scenario_hash is None and len(hashes) > 1:
        raise ConfigError(
            f"the database holds {len(hashes)} scenarios; choose one with {{scenario_hash}} or "
            f"{{scenario_file}} FILE (cbfsweep scenarios lists them): {', '.join(hashes)}",
            inputs=("scenario_hash", "scenario_file"),
        )
    if frame.empty:
        which = f"scenario {scenario_hash}" if scenario_hash else "the database"
        raise StoreError(f"{which} has no good scored run to put in the training table")
    table = frame.loc[:, list(DATASET_COLUMNS)].reset_index(drop=True)
    table["rank"] = table["rank"].astype(int)
    return table


def robust_top_k(store: ResultsStore, k: int = 5, scenario_hash: str | None = None) -> pd.DataFrame:
    """The robust training table: per r_o the ``k`` best robust-good gain pairs by their
    stored robust score (``cbfsweep score --robust``, docs/scoring.md); the columns and order
    of :func:`top_k`, and ``score_kind`` (``robust``, :mod:`~cbfsweep.pipeline.table_score`).

    Raises:
        ConfigError: ``k`` < 1, or robust scores of several scenarios and none chosen.
        StoreError: No robust scores, or no robust-good pair of the chosen scenario.
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ConfigError(f"top-k must be a positive integer, got {k!r}")
    frame = stored_robust_scores(store, scenario_hash)
    if frame.empty:
        which = f"scenario {scenario_hash}" if scenario_hash else "the database"
        raise StoreError(
            f"{which} has no robust scores; sweep sampled plants ({{samples}} N) and score "
            "them ({robust}) first",
            inputs=("samples", "robust"),
        )
    hashes = sorted(frame["scenario_hash"].unique())
    if scenario_hash is None and len(hashes) > 1:
        raise ConfigError(
            f"the database holds robust scores of {len(hashes)} scenarios; choose one with "
            f"{{scenario_hash}} or {{scenario_file}} FILE: {', '.join(hashes)}",
            inputs=("scenario_hash", "scenario_file"),
        )
    ranked = frame[frame["rank"].notna() & (frame["rank"] <= k)]
    if ranked.empty:
        which = f"scenario {scenario_hash}" if scenario_hash else "the database"
        raise StoreError(f"{which} has no robust-good gain pair to put in the training table")
    table = ranked.loc[:, list(DATASET_COLUMNS)].sort_values(["r_o", "rank"])
    table = table.reset_index(drop=True)
    table["rank"] = table["rank"].astype(int)
    return with_score(table, "robust")


def family_table(ranked: pd.DataFrame, features: pd.DataFrame) -> pd.DataFrame:
    """The family table: ranked runs of the scenarios with feature values, features joined.

    Args:
        ranked: :func:`~cbfsweep.results.score.ranked_runs` (top k of each scenario and r_o).
        features: :func:`~cbfsweep.results.features.feature_frame` (by scenario_hash).

    Returns:
        Columns ``r_o``, the features, ``scenario_hash, k1, k2, score, rank`` (the
        canonical form of :func:`validate_dataset`, as ``build-dataset`` writes it).
        Scenarios without a value for every feature column (not points of a family, or of
        a family of other axes) are left out, with a warning.

    Raises:
        StoreError: No scenario point has a good scored run.
    """
    complete = features.dropna(axis=0, how="any")
    keep = ranked["scenario_hash"].astype(str).isin(set(map(str, complete.index)))
    left_out = sorted(set(ranked.loc[~keep, "scenario_hash"].astype(str)))
    if left_out:
        logger.warning(
            "%d scenario(s) without every feature column (%s) are left out of the family table: %s",
            len(left_out),
            ", ".join(map(str, features.columns)),
            ", ".join(left_out),
        )
    part = ranked.loc[keep, ["r_o", "k1", "k2", "score", "rank", "scenario_hash"]]
    if part.empty:
        raise StoreError("no scenario point of the family has a good scored run")
    values = complete.reindex(part["scenario_hash"].astype(str).to_numpy())
    values.index = part.index
    table = pd.concat([part[["r_o"]], values, part.drop(columns="r_o")], axis=1)
    return validate_dataset(table, source="family table")


def write_dataset(table: pd.DataFrame, path: Path | str) -> Path:
    """Write the training table as CSV or Parquet (by suffix), atomically.

    The canonical form of ``table`` (:func:`validate_dataset`), with the ``score_kind`` column
    of a table ranked by the robust score (:mod:`~cbfsweep.pipeline.table_score`).

    Raises:
        ConfigError: The suffix is not ``.csv`` or ``.parquet``, or the file cannot be written.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ConfigError(f"{path}: the training table must end in .csv or .parquet")
    score = table_score(table, source=str(path))
    table = with_score(validate_dataset(table, source=str(path)), score)
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder; give the training table's file name")

    def write(tmp: Path) -> None:
        if suffix == ".csv":
            table.to_csv(tmp, index=False)
        else:
            table.to_parquet(tmp, index=False)

    return write_atomically(path, write, error=ConfigError)


def read_dataset(path: Path | str) -> pd.DataFrame:
    """Read and validate a training table written by :func:`write_dataset`.

    Raises:
        ConfigError: Missing or unreadable file, unknown format, or a table that fails
            :func:`validate_dataset`.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ConfigError(f"{path}: a training table must end in .csv or .parquet")
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        table = pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)
    except pd.errors.EmptyDataError:
        raise ConfigError(f"{path}: the training table is empty") from None
    except Exception as exc:  # pandas/pyarrow raise many types for a corrupt file
        raise ConfigError(f"{path}: cannot read the training table: {exc}") from None
    return validate_dataset(table, source=str(path))


def validate_dataset(table: pd.DataFrame, source: str = "training table") -> pd.DataFrame:
    """Check the columns and values of a training table and return its canonical form.

    The canonical form has exactly :data:`DATASET_COLUMNS` as float (``rank``: int) columns,
    sorted by r_o then rank. A family table (:func:`is_family_table`) keeps its feature
    columns (float, after ``r_o``) and ``scenario_hash`` (str, after the features):
    ``r_o, <features>, scenario_hash, k1, k2, score, rank``, sorted by the features, then
    scenario_hash, r_o and rank.

    Raises:
        ConfigError: Missing columns, no rows, non-numeric or non-finite values, a value
            beyond ±:data:`MAX_TABLE_MAGNITUDE`, r_o ≤ 0, gains ≤ 0, a rank below 1 (the
            message names the first such row, counted from 1), or (family) an empty
            scenario_hash or a feature column of no name.
    """
    missing = [c for c in DATASET_COLUMNS if c not in table.columns]
    if missing:
        raise ConfigError(
            f"{source}: missing column(s) {', '.join(missing)}; "
            f"expected {', '.join(DATASET_COLUMNS)}, found {', '.join(map(str, table.columns))}"
        )
    if table.empty:
        raise ConfigError(f"{source}: the training table has no rows")
    table_score(table, source)  # a score_kind column holds one known score
    features = feature_columns(table)
    out = pd.DataFrame(index=range(len(table)))
    if is_family_table(table):
        hashes = table["scenario_hash"].reset_index(drop=True)
        if hashes.isna().any() or not all(isinstance(h, str) and h for h in hashes):
            raise ConfigError(f"{source}: column scenario_hash must hold non-empty strings")
    for column in ("r_o", *features, *DATASET_COLUMNS[1:]):
        values = pd.to_numeric(table[column].reset_index(drop=True), errors="coerce")
        array = values.to_numpy(dtype=float, na_value=math.nan)
        if not np.all(np.isfinite(array)):
            bad = int((~np.isfinite(array)).sum())
            raise ConfigError(
                f"{source}: column {column} has {bad} missing or non-finite value(s), "
                f"the first in row {_first_row(~np.isfinite(array))}"
            )
        if np.any(np.abs(array) > MAX_TABLE_MAGNITUDE):
            row = _first_row(np.abs(array) > MAX_TABLE_MAGNITUDE)
            raise ConfigError(
                f"{source}: row {row}: {column} = {array[row - 1]:g}, beyond the "
                f"±{MAX_TABLE_MAGNITUDE:g} a training table may hold"
            )
        out[column] = array
    for column, label in (("r_o", "r_o [m]"), ("k1", "k1"), ("k2", "k2")):
        if (out[column] <= 0).any():
            row = _first_row(out[column].to_numpy() <= 0)
            raise ConfigError(
                f"{source}: row {row}: {label} must be positive, found "
                f"{float(out[column].iloc[row - 1]):g}"
            )
    ranks = out["rank"].to_numpy()
    if (ranks < 1).any() or not np.all(ranks == np.round(ranks)):
        row = _first_row((ranks < 1) | (ranks != np.round(ranks)))
        raise ConfigError(
            f"{source}: row {row}: rank must hold integers ≥ 1, found {ranks[row - 1]:g}"
        )
    out["rank"] = out["rank"].astype(int)
    if not is_family_table(table):
        return out.sort_values(["r_o", "rank"], kind="stable").reset_index(drop=True)
    if any(not isinstance(c, str) or not c.strip() or c.startswith("Unnamed") for c in features):
        raise ConfigError(f"{source}: a feature column has no name: {list(features)}")
    out.insert(1 + len(features), "scenario_hash", hashes.astype(str))
    order = [*features, "scenario_hash", "r_o", "rank"]
    return out.sort_values(order, kind="stable").reset_index(drop=True)


def _first_row(bad: npt.NDArray[np.bool_]) -> int:
    """The first row (counted from 1, below a CSV's header line) where ``bad`` holds."""
    return int(np.flatnonzero(bad)[0]) + 1


def dataset_sha256(table: pd.DataFrame) -> str:
    """SHA-256 of the canonical form of a training table (the same for its CSV and Parquet)."""
    canonical = validate_dataset(table)
    text = canonical.to_csv(index=False, lineterminator="\n")
    return hashlib.sha256(text.encode()).hexdigest()


def database_scenario_hash(store: ResultsStore, scenario_hash: str | None = None) -> str:
    """The scenario of the database's runs: ``scenario_hash`` if given, else the only one.

    Raises:
        ConfigError: Several scenarios and none chosen, or the chosen one has no runs.
        StoreError: The database has no runs.
    """
    frame = store.query("scenario_hashes", {})
    hashes = list(frame["scenario_hash"])
    if not hashes:
        raise StoreError("the database has no runs")
    if scenario_hash is not None:
        if scenario_hash not in hashes:
            raise ConfigError(
                f"no runs of scenario {scenario_hash!r}; the database has: {', '.join(hashes)}"
            )
        return scenario_hash
    if len(hashes) > 1:
        raise ConfigError(
            f"the database holds {len(hashes)} scenarios; choose one with {{scenario_hash}} or "
            f"{{scenario_file}} FILE (cbfsweep scenarios lists them): {', '.join(hashes)}",
            inputs=("scenario_hash", "scenario_file"),
        )
    return str(hashes[0])


def scenario_differences(scenario: Scenario, reference: Scenario) -> dict[str, tuple[Any, Any]]:
    """The fields in which ``scenario`` differs from ``reference``: name -> (its, reference's).

    Values are those of :meth:`Scenario.field_values` (tuples as lists), in field order.
    """
    mine, theirs = scenario.field_values(), reference.field_values()
    return {name: (mine[name], theirs[name]) for name in mine if mine[name] != theirs[name]}


def stored_scenarios(store: Store) -> list[tuple[str, Scenario, int]]:
    """(hash, scenario, run count) of every scenario the database's runs use, most runs first."""
    frame = store.query("scenario_hashes", {})
    return [
        (str(key), store.scenario(str(key)), int(runs))
        for key, runs in zip(frame["scenario_hash"], frame["runs"], strict=True)
    ]


def resolve_scenario_hash(
    store: ResultsStore,
    scenario_hash: str | None = None,
    scenario_file: Path | str | None = None,
) -> str:
    """The scenario a command works on: ``scenario_hash``, ``scenario_file``, or the only one.

    A TOML file is read as :func:`cbfsweep.core.config.load_scenario` reads it and matched to the
    database by its hash; given both, they must name the same scenario.

    Raises:
        ConfigError: The two options name different scenarios, a malformed file, a scenario
            without runs in the database, or several scenarios and none chosen.
        StoreError: The database has no runs.
    """
    if scenario_file is not None:
        from_file = hash_of_scenario(load_scenario(scenario_file))
        if scenario_hash is not None and scenario_hash != from_file:
            raise ConfigError(
                f"{{scenario_hash}} {scenario_hash} and {{scenario_file}} {scenario_file} (hash "
                f"{from_file}) name different scenarios; give one of them",
                inputs=("scenario_hash", "scenario_file"),
                value=scenario_hash,
            )
        hashes = list(store.query("scenario_hashes", {})["scenario_hash"])
        if hashes and from_file not in hashes:
            raise ConfigError(
                f"{scenario_file}: the database has no runs of this scenario (hash {from_file}); "
                f"it has: {', '.join(hashes)} (cbfsweep scenarios lists them)",
                field="scenario_file",
                value=scenario_file,
            )
        scenario_hash = from_file
    return database_scenario_hash(store, scenario_hash)


__all__ = [
    "DATASET_COLUMNS",
    "FAMILY_FIXED_COLUMNS",
    "FORMATS",
    "database_scenario_hash",
    "dataset_sha256",
    "family_table",
    "feature_columns",
    "grid_gain_range",
    "is_family_table",
    "read_dataset",
    "resolve_scenario_hash",
    "robust_top_k",
    "scenario_differences",
    "stored_scenarios",
    "top_k",
    "validate_dataset",
    "write_dataset",
]
