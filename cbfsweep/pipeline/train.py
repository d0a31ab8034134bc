"""Training a gain model from a table, with its cross-validations (``cbfsweep train``).

:func:`train_in_database` fits the model (:func:`cbfsweep.pipeline.surrogate.fit_model`) and,
when asked, cross-validates it in simulation through the sweep engine: leave-one-radius-out
(:func:`cbfsweep.pipeline.validate.simulated_cv`) for a table of r_o alone, leave-one-scenario-out
(:func:`cbfsweep.pipeline.validate.leave_one_scenario_out`) for a family table; the held-out runs
go into the results database under sweeps that never enter a training table.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..core.config import Scenario, load_scenario, scenario_hash
from ..exceptions import ConfigError, StoreError
from ..results.score import (
    scoring_inputs,
)
from ..results.store import Store
from .cross_validation import cv_summary, leave_one_radius_out
from .dataset import (
    DATASET_COLUMNS,
    grid_gain_range,
    is_family_table,
    read_dataset,
    resolve_scenario_hash,
)
from .scenario_features import unlearned_differences
from .surrogate import (
    FEATURES,
    PAPER_GAIN_RANGE,
    GainModel,
    feature_table,
    fit_model,
    table_features,
)
from .validate import (
    held_out_sweep,
    leave_one_scenario_out,
    loso_summary,
    scored_effort,
    simulated_cv,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Training:
    """What ``cbfsweep train`` did.

    Attributes:
        model: The fitted model, its metadata carrying the cross-validation figures.
        folds: Leave-one-radius-out folds (None below three radii).
        simulated: One row per fold simulated (``--simulate-cv``), else None.
        summary: The CV figures (None without folds); with ``simulated``, also
            ``good_folds`` and ``score_vs_grid``.
        loso: Leave-one-scenario-out rows (``--loso``, :func:`leave_one_scenario_out`), else
            None.
        loso_summary: Their :func:`loso_summary`, else None.
    """

    model: GainModel
    folds: pd.DataFrame | None
    simulated: pd.DataFrame | None
    summary: dict[str, float] | None
    loso: pd.DataFrame | None = None
    loso_summary: dict[str, float] | None = None


def read_training_table(path: Path | str) -> pd.DataFrame:
    """A training table with its feature and ``scenario_hash`` columns (a family's too).

    :func:`read_dataset` checks it and gives its error messages; the columns it does not keep
    are read from the same file.
    """
    read_dataset(path)
    path = Path(path)
    raw = pd.read_csv(path) if path.suffix.lower() == ".csv" else pd.read_parquet(path)
    ignored = [str(c) for c in raw.columns if str(c) not in (*DATASET_COLUMNS,)]
    if not is_family_table(raw) and ignored:
        logger.warning(
            "%s: column(s) %s are not learned: a table without a scenario_hash column is a "
            "single-scenario table, whose one feature is r_o",
            path,
            ", ".join(ignored),
        )
    return feature_table(raw)


def family_scenario(store: Store, table: pd.DataFrame) -> Scenario:
    """The scenario a family model records: that of the table's first point.

    Every other point's scenario may differ from it only in the table's features.

    Raises:
        ConfigError: A point the database lacks, or points that differ in a field that is not
            a feature (the family varies something the model would not learn).
    """
    features = table_features(table)
    points = list(dict.fromkeys(table["scenario_hash"]))
    known = set(store.query("scenario_hashes", {})["scenario_hash"])
    absent = [key for key in points if key not in known]
    if absent:
        raise ConfigError(
            f"the database has no runs of the table's scenario(s) {', '.join(absent)}"
        )
    reference = store.scenario(points[0])
    for key in points[1:]:
        differences = unlearned_differences(store.scenario(key), reference, features)
        if differences:
            raise ConfigError(
                f"the table's scenarios {key} and {points[0]} differ in "
                f"{', '.join(differences)}, which are not feature columns of the table"
            )
    return reference


def _training_gain_range(store: Store, family: bool) -> tuple[float, float]:
    """The gains a model trained from ``store`` clips its predictions to: those of its grid
    runs; for a family table from a database without grid runs (a family built by search,
    ``build-dataset``), the paper grid's range, the box the builtin family's searches explore.

    Raises:
        StoreError: A single-scenario table and a database without grid runs.
    """
    try:
        return grid_gain_range(store)
    except StoreError:
        if not family:
            raise
        logger.info(
            "%s has no grid runs (a family built by search): gains clipped to the paper "
            "grid's range [%g, %g]",
            store.path,
            *PAPER_GAIN_RANGE,
        )
        return PAPER_GAIN_RANGE


def train_in_database(
    dataset_path: Path,
    kind: str,
    *,
    seed: int = 0,
    target_space: str = "linear",
    db: Path | None = None,
    simulate_cv: bool = False,
    jobs: int = 2,
    scenario_hash_option: str | None = None,
    scenario_file: Path | None = None,
    loso: bool = False,
    top_ranks: int | None = None,
) -> Training:
    """Fit a model on a training table, cross-validate it and (``simulate_cv``) simulate the folds.

    ``db``: the sweep the table came from: the gains' clipping range and the scenario (a
    family table's database may hold no grid runs, a family built by search: the paper grid's
    range, :func:`_training_gain_range`); with
    ``simulate_cv`` it is opened for writing and the fold runs are stored in it under the
    held-out sweep ``validate:<kind>:cv``. A family table (feature columns besides r_o) is fitted
    on every feature; it records the scenario of its first point (from ``db``); leave-one-radius-out
    is skipped, and ``loso`` runs :func:`leave_one_scenario_out` instead (runs stored under
    ``validate:<kind>:loso``). Nothing is written to the model file here.

    Raises:
        ConfigError: ``simulate_cv``, ``loso`` or ``scenario_hash_option`` without ``db``;
            ``loso`` on a single-scenario table, ``simulate_cv`` on a family table; a bad
            table.
    """
    if simulate_cv and db is None:
        raise ConfigError(
            "{simulate_cv} needs {db}, the sweep the table was taken from",
            inputs=("simulate_cv", "db"),
            value=simulate_cv,
        )
    if loso and db is None:
        raise ConfigError(
            "{loso} needs {db}, the database the family was swept into",
            inputs=("loso", "db"),
            value=loso,
        )
    if scenario_hash_option is not None and db is None:
        raise ConfigError(
            "{scenario_hash} needs {db}, the database that holds the scenario",
            inputs=("scenario_hash", "db"),
            value=scenario_hash_option,
        )
    table = read_training_table(dataset_path)
    family = table_features(table) != FEATURES
    if loso and not family:
        raise ConfigError(
            "{loso} leaves scenario points out: it needs a family table (feature columns "
            "besides r_o); a single-scenario table is cross-validated by radius ({simulate_cv})",
            inputs=("loso", "simulate_cv"),
            value=loso,
        )
    if simulate_cv and family:
        raise ConfigError(
            "{simulate_cv} is leave-one-radius-out, for a single-scenario table; a family "
            "table is cross-validated with {loso}",
            inputs=("simulate_cv", "loso"),
            value=simulate_cv,
        )
    if family and "scenario_hash" not in table.columns and db is not None:
        raise ConfigError(
            f"{dataset_path}: a family table needs its scenario_hash column to be matched to "
            "{db}",
            inputs=("db",),
        )
    gain_range = PAPER_GAIN_RANGE
    scenario: Scenario | None = None
    store = Store.open(db, read_only=not (simulate_cv or loso)) if db is not None else None
    try:
        if store is not None:
            gain_range = _training_gain_range(store, family)
            if family and scenario_hash_option is None and scenario_file is None:
                scenario = family_scenario(store, table)
                key = scenario_hash(scenario)
            else:
                key = resolve_scenario_hash(store, scenario_hash_option, scenario_file)
                scenario = store.scenario(key)
        elif scenario_file is not None:
            scenario = load_scenario(scenario_file)
        fitted = fit_model(
            table,
            kind,
            seed,
            target_space,
            gain_range,
            str(dataset_path),
            scenario,
            top_ranks=top_ranks,
        )
        enough = not family and table["r_o"].nunique() >= 3
        folds = leave_one_radius_out(table, kind, seed, target_space, top_ranks) if enough else None
        closed = None
        if simulate_cv and folds is not None and store is not None and scenario is not None:
            runs = scoring_inputs(store)
            closed = simulated_cv(
                folds,
                runs[runs["scenario_hash"] == key],
                scenario,
                store=store,
                sweep=f"{held_out_sweep(kind)}:cv",
                gain_range=gain_range,
                jobs=jobs,
                effort=scored_effort(store),
            )
        loso_rows = None
        if loso and store is not None:
            loso_rows = leave_one_scenario_out(
                table,
                store,
                kind,
                seed=seed,
                target_space=target_space,
                gain_range=gain_range,
                jobs=jobs,
                effort=scored_effort(store),
                top_ranks=top_ranks,
            )
    finally:
        if store is not None:
            store.close()
    summary = cv_summary(folds) if folds is not None else None
    if summary is not None and closed is not None:
        summary["good_folds"] = int(closed["good_run"].sum())
        summary["score_vs_grid"] = float(closed["score_vs_grid"].fillna(0.0).mean())
    loso_figures = loso_summary(loso_rows) if loso_rows is not None else None
    fitted = fitted.with_cv(summary, folds, closed).with_loso(loso_figures, loso_rows)
    return Training(fitted, folds, closed, summary, loso_rows, loso_figures)


__all__ = [
    "Training",
    "family_scenario",
    "read_training_table",
    "train_in_database",
]
