"""Training a gain model from a table, with its cross-validations (``cbfsweep train``).

:func:`train_in_database` fits the model (:func:`cbfsweep.pipeline.surrogate.fit_model`) and,
when asked, cross-validates it in simulation through the sweep engine: leave-one-radius-out
(:func:`cbfsweep.pipeline.validate.simulated_cv`) for a table of r_o alone, leave-one-scenario-out
(:func:`cbfsweep.pipeline.loso.leave_one_scenario_out`) for a family table; the held-out runs
go into the results database under sweeps that never enter a training table.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import pandas as pd

from ..core.config import Scenario, load_scenario, scenario_hash
from ..exceptions import ConfigError, StoreError
from ..results.score import scoring_inputs
from ..results.store import Store
from .cross_validation import FitSettings, cv_summary, leave_one_radius_out
from .dataset import (
    DATASET_COLUMNS,
    grid_gain_range,
    is_family_table,
    read_dataset,
    resolve_scenario_hash,
)
from .held_out import HeldOut, held_out_sweep, scored_effort
from .loso import leave_one_scenario_out, loso_summary
from .scenario_features import unlearned_differences
from .surrogate import (
    FEATURES,
    PAPER_GAIN_RANGE,
    GainModel,
    feature_table,
    fit_model,
    table_features,
)
from .table_score import SCORE_COLUMN, table_score
from .validate import simulated_cv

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
    are read from the same file. The score that ranked it (``paper`` or ``robust``,
    :func:`~cbfsweep.pipeline.table_score.table_score`) is the table's ``attrs["score"]``.
    """
    read_dataset(path)
    path = Path(path)
    raw = pd.read_csv(path) if path.suffix.lower() == ".csv" else pd.read_parquet(path)
    known = (*DATASET_COLUMNS, SCORE_COLUMN)
    ignored = [str(c) for c in raw.columns if str(c) not in known]
    if not is_family_table(raw) and ignored:
        logger.warning(
            "%s: column(s) %s are not learned: a table without a scenario_hash column is a "
            "single-scenario table, whose one feature is r_o",
            path,
            ", ".join(ignored),
        )
    table = feature_table(raw)
    table.attrs["score"] = table_score(raw, str(path))
    return table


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


@dataclass(frozen=True)
class TrainingOptions:
    """Where ``train`` finds its scenario and which cross-validations it simulates.

    Attributes:
        db: The sweep the table came from: the gains' clipping range and the scenario (a
            family table's database may hold no grid runs, a family built by search: the
            paper grid's range, :func:`_training_gain_range`). Opened for writing with
            ``simulate_cv`` or ``loso``.
        simulate_cv: Simulate each leave-one-radius-out fold (a table of r_o alone), stored
            under ``validate:<kind>:cv``.
        loso: Leave each scenario point of a family table out (:func:`leave_one_scenario_out`),
            stored under ``validate:<kind>:loso``.
        jobs: Parallel simulations of those runs.
        scenario_hash: The scenario in ``db`` the model records (default: the table's).
        scenario_file: A TOML file whose ``[scenario]`` names it instead (or, without ``db``,
            is recorded as it is).
    """

    db: Path | None = None
    simulate_cv: bool = False
    loso: bool = False
    jobs: int = 2
    scenario_hash: str | None = None
    scenario_file: Path | None = None

    def check(self) -> None:
        """Refuse options that need a database given without one.

        Raises:
            ConfigError: ``simulate_cv``, ``loso`` or ``scenario_hash`` without ``db``.
        """
        if self.db is not None:
            return
        if self.simulate_cv:
            raise ConfigError(
                "{simulate_cv} needs {db}, the sweep the table was taken from",
                inputs=("simulate_cv", "db"),
                value=self.simulate_cv,
            )
        if self.loso:
            raise ConfigError(
                "{loso} needs {db}, the database the family was swept into",
                inputs=("loso", "db"),
                value=self.loso,
            )
        if self.scenario_hash is not None:
            raise ConfigError(
                "{scenario_hash} needs {db}, the database that holds the scenario",
                inputs=("scenario_hash", "db"),
                value=self.scenario_hash,
            )


def _check_table(table: pd.DataFrame, dataset_path: Path, options: TrainingOptions) -> bool:
    """Whether ``table`` is a family table; refuses the cross-validation it cannot have.

    Raises:
        ConfigError: ``loso`` on a single-scenario table, ``simulate_cv`` on a family table, a
            family table without its ``scenario_hash`` column matched to ``db``.
    """
    family = table_features(table) != FEATURES
    if options.loso and not family:
        raise ConfigError(
            "{loso} leaves scenario points out: it needs a family table (feature columns "
            "besides r_o); a single-scenario table is cross-validated by radius ({simulate_cv})",
            inputs=("loso", "simulate_cv"),
            value=options.loso,
        )
    if options.simulate_cv and family:
        raise ConfigError(
            "{simulate_cv} is leave-one-radius-out, for a single-scenario table; a family "
            "table is cross-validated with {loso}",
            inputs=("simulate_cv", "loso"),
            value=options.simulate_cv,
        )
    if family and "scenario_hash" not in table.columns and options.db is not None:
        raise ConfigError(
            f"{dataset_path}: a family table needs its scenario_hash column to be matched to "
            "{db}",
            inputs=("db",),
        )
    return family


def _recorded_scenario(
    store: Store | None, table: pd.DataFrame, family: bool, options: TrainingOptions
) -> tuple[Scenario | None, str | None]:
    """The scenario the model records and its hash in ``store``: the table's (a family's first
    point), the one ``options`` choose there, or ``scenario_file`` without a database (no
    hash)."""
    if store is None:
        if options.scenario_file is None:
            return None, None
        return load_scenario(options.scenario_file), None
    if family and options.scenario_hash is None and options.scenario_file is None:
        scenario = family_scenario(store, table)
        return scenario, scenario_hash(scenario)
    key = resolve_scenario_hash(store, options.scenario_hash, options.scenario_file)
    return store.scenario(key), key


def _simulated_folds(
    store: Store, folds: pd.DataFrame, scenario: Scenario, key: str, kind: str, held_out: HeldOut
) -> pd.DataFrame:
    """``simulated_cv`` of the leave-one-radius-out folds against the scenario's own runs."""
    runs = scoring_inputs(store)
    return simulated_cv(
        folds,
        runs[runs["scenario_hash"] == key],
        scenario,
        store=store,
        sweep=f"{held_out_sweep(kind)}:cv",
        held_out=held_out,
    )


def train_in_database(
    dataset_path: Path,
    fit: FitSettings | None = None,
    options: TrainingOptions | None = None,
) -> Training:
    """Fit a model on a training table, cross-validate it and simulate the folds if asked.

    A table of r_o alone is cross-validated leave-one-radius-out (three radii or more;
    ``simulate_cv`` simulates the folds); a family table (feature columns besides r_o) is
    fitted on every feature, records the scenario of its first point (from ``db``) and is
    cross-validated by ``loso``. Nothing is written to the model file here.

    Raises:
        ConfigError: An option that needs ``db`` without it (:meth:`TrainingOptions.check`),
            a cross-validation the table cannot have (:func:`_check_table`), a bad table.
    """
    fit = fit if fit is not None else FitSettings()
    options = options if options is not None else TrainingOptions()
    options.check()
    table = read_training_table(dataset_path)
    score = str(table.attrs.get("score", "paper"))
    family = _check_table(table, dataset_path, options)
    writes = options.simulate_cv or options.loso
    store = Store.open(options.db, read_only=not writes) if options.db is not None else None
    try:
        gain_range = PAPER_GAIN_RANGE if store is None else _training_gain_range(store, family)
        scenario, key = _recorded_scenario(store, table, family, options)
        fitted = fit_model(
            table, fit, gain_range=gain_range, dataset_path=str(dataset_path), scenario=scenario
        )
        fitted = GainModel(fitted.estimator, replace(fitted.metadata, score=score))
        folds = None
        if not family and table["r_o"].nunique() >= 3:
            folds = leave_one_radius_out(table, fit.kind, fit.seed, fit.target_space, fit.top_ranks)
        closed = loso_rows = None
        if store is not None:
            held_out = HeldOut(gain_range, jobs=options.jobs, effort=scored_effort(store))
            if options.simulate_cv and folds is not None and scenario is not None and key:
                closed = _simulated_folds(store, folds, scenario, key, fit.kind, held_out)
            if options.loso:
                loso_rows = leave_one_scenario_out(table, store, fit, held_out)
    finally:
        if store is not None:
            store.close()
    return _training(fitted, folds, closed, loso_rows)


def _training(
    fitted: GainModel,
    folds: pd.DataFrame | None,
    closed: pd.DataFrame | None,
    loso_rows: pd.DataFrame | None,
) -> Training:
    """The :class:`Training`: the CV figures computed and recorded in the model's metadata."""
    summary = cv_summary(folds) if folds is not None else None
    if summary is not None and closed is not None:
        summary["good_folds"] = int(closed["good_run"].sum())
        summary["score_vs_grid"] = float(closed["score_vs_grid"].fillna(0.0).mean())
    loso_figures = loso_summary(loso_rows) if loso_rows is not None else None
    fitted = fitted.with_cv(summary, folds, closed).with_loso(loso_figures, loso_rows)
    return Training(fitted, folds, closed, summary, loso_rows, loso_figures)


__all__ = [
    "FitSettings",
    "Training",
    "TrainingOptions",
    "family_scenario",
    "read_training_table",
    "train_in_database",
]
