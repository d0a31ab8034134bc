"""The gain-prediction model: features → (κ1, κ2), trained on the top-k table (the paper's NN).

The features are r_o [m] (the paper's one input) and, for a table of a scenario family
(``dataset`` of a grid with scenario axes), every feature column of the table: scenario fields
such as ``obstacle_phase`` or ``t_move`` [s] (:func:`table_features`). Three kinds, all
scikit-learn estimators inside one
``TransformedTargetRegressor(Pipeline(StandardScaler, model), target scaling)``, so every input
is standardised before the model sees it:

- ``mlp``: the paper's network, an ``MLPRegressor`` with tanh hidden units, inputs the
  features, two outputs κ1, κ2 whose targets are scaled to [0, 1] (``MinMaxScaler``); fitted
  with L-BFGS and an L2 penalty from a seeded initialisation, so the same table and seed give
  the same model.
- ``gp``: a ``GaussianProcessRegressor`` (constant × RBF + white noise; with several features
  the RBF has one length scale per feature) on the same scaled targets; it also gives a 95 %
  predictive interval per gain, mean ± 1.96 σ mapped back through the target scaling (the
  white-noise term makes it an interval for a top-k run, not only for the mean).
- ``interp``: the baseline, on the rank-1 (best) gains of each training point. With r_o alone,
  piecewise-linear interpolation in r_o, held constant outside the trained range; with more
  features, the best gains of the nearest training point in the standardised features
  (nearest neighbour: a crossed family grid is degenerate for a Delaunay triangulation, and a
  nearest neighbour never leaves the gains the grid tried).

A model with one feature is the same estimator, fitted on the same rows, as before features
existed, so the paper's single-feature results do not change.

With ``target_space="log"`` the targets are log κ before the [0, 1] scaling (the grid is
roughly logarithmic); the default ``linear`` is the paper's scaling.

A model file (suffix ``.skops``) is a :mod:`skops.io` archive of a dict ``{"format",
"format_version", "estimator", "metadata"}`` with the metadata as a JSON string. skops stores
the estimator's parameters as ``.npy`` arrays plus a JSON schema of the objects, and on loading
it builds only types it is told to trust: the ones skops itself trusts (scikit-learn estimators,
numpy) and :data:`TRUSTED_TYPES`. A file naming any other type is refused before anything is
built, so a shared model file cannot run code. A pickle (the joblib files of format version 1)
can run code while it is read, so it is refused without being unpickled.
"""

from __future__ import annotations

import importlib.metadata
import json
import logging
import math
import platform
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
import skops.io as sio
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.compose import TransformedTargetRegressor
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import FunctionTransformer, MinMaxScaler, StandardScaler

from .. import __version__
from ..core.config import Scenario, scenario_from_dict, scenario_hash
from ..exceptions import ConfigError, ModelError
from ..results.files import file_head, write_atomically
from ..results.json_files import check_shape, parse_json
from .dataset import dataset_sha256, feature_columns, validate_dataset
from .scenario_features import (
    is_scenario_feature,
    scenario_feature_values,
    unlearned_differences,
)

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]

MODEL_KINDS = ("mlp", "gp", "interp")
TARGET_SPACES = ("linear", "log")
#: The feature every model has, first: the obstacle radius [m] (given as ``--r-o``, not a
#: scenario field).
RADIUS_FEATURE = "r_o"
#: The features of a model trained on a single-scenario table (the paper's network).
FEATURES = (RADIUS_FEATURE,)
TARGETS = ("k1", "k2")
#: κ range of the paper grid [1, 100]: predictions are clipped to it when no other is given.
PAPER_GAIN_RANGE = (1.0, 100.0)
#: Hidden layers of the MLP (our choice; two small tanh layers suffice for a 1-D input).
MLP_HIDDEN = (10, 10)
#: L2 penalty of the MLP. Chosen among 1e-3, 0.1 and 1 by simulated leave-one-radius-out CV on
#: the paper sweep: the top-5 table mixes two clusters of gains per radius, and the weaker
#: penalties fit wiggles between them whose gains collide at a held-out radius (docs/scoring.md).
MLP_ALPHA = 1.0
#: z of the two-sided 95 % interval of a normal distribution.
Z95 = 1.959963984540054

MODEL_FORMAT = "cbfsweep-gain-model"
#: 1: a joblib pickle (refused, it can run code); 2: a skops archive (r_o only); 3: the same
#: with the feature names' trained ranges in the metadata (``feature_ranges``).
MODEL_FORMAT_VERSION = 3
#: Format versions :meth:`GainModel.load` reads (a version-2 file is a model of r_o alone).
READABLE_FORMAT_VERSIONS = (2, 3)
#: Suffix of a model file.
MODEL_SUFFIX = ".skops"
#: Types a model file may hold beyond those skops trusts by default: the GP kernel and the
#: interpolation baseline. Any other type in a file is refused before the file is loaded.
TRUSTED_TYPES = (
    "cbfsweep.pipeline.surrogate.BestGainInterpolator",
    "sklearn.gaussian_process.kernels.ConstantKernel",
    "sklearn.gaussian_process.kernels.Product",
    "sklearn.gaussian_process.kernels.RBF",
    "sklearn.gaussian_process.kernels.Sum",
    "sklearn.gaussian_process.kernels.WhiteKernel",
)
#: First bytes of a zip archive (a skops file is one).
_ZIP_MAGIC = b"PK\x03\x04"
#: First bytes of a pickle (protocol ≥ 2) and of joblib's compressed pickles.
_PICKLE_MAGICS = (b"\x80", b"\x78", b"\x1f\x8b", b"BZh", b"\xfd7zXZ", b"]\x00\x00", b'\x04"M\x18')
_PICKLE_SUFFIXES = (".joblib", ".pkl", ".pickle")
#: The types of the metadata's fields as :meth:`ModelMetadata.as_dict` writes them
#: (``results.json_files``); the values are checked when the metadata is built.
METADATA_SHAPE = {
    "kind": "string",
    "seed": "integer",
    "target_space": "string",
    "features": ["string"],
    "targets": ["string"],
    "dataset_sha256": "string",
    "dataset_rows": "integer",
    "r_o_values": ["number"],
    "gain_range": ["number"],
    "versions?": {"*": "string"},
    "created_at?": "string",
    "dataset_path?": "string",
    "scenario_hash?": "string",
    "feature_ranges?": "any",
    "top_ranks?": "integer?",
}


class BestGainInterpolator(RegressorMixin, BaseEstimator):
    """The baseline: interpolation of y over one feature, nearest neighbour over several.

    One feature: piecewise-linear in it, constant outside its range. Several features X of
    shape (n, d): y of the nearest knot (Euclidean distance in X as given, standardised by the
    pipeline's scaler; ties go to the first knot in sorted order). Rows with the same feature
    values are averaged. Fit it on the rank-1 rows only to get "the best gains of the nearest
    training point".
    """

    def fit(self, X: Array, y: Array) -> BestGainInterpolator:
        points = np.asarray(X, dtype=float).reshape(len(X), -1)
        targets = np.asarray(y, dtype=float).reshape(len(points), -1)
        knots, inverse = np.unique(points, axis=0, return_inverse=True)
        inverse = np.asarray(inverse).reshape(-1)
        self.y_ = np.stack([targets[inverse == i].mean(axis=0) for i in range(len(knots))])
        self.n_features_in_ = points.shape[1]
        if self.n_features_in_ == 1:
            self.x_ = knots[:, 0]
        else:
            self.points_ = knots
        return self

    def predict(self, X: Array) -> Array:
        points = np.asarray(X, dtype=float).reshape(len(X), -1)
        if points.shape[1] != self.n_features_in_:
            raise ValueError(
                f"X has {points.shape[1]} features, "
                f"the baseline was fitted on {self.n_features_in_}"
            )
        if self.n_features_in_ == 1:
            x = points[:, 0]
            columns = [np.interp(x, self.x_, self.y_[:, j]) for j in range(self.y_.shape[1])]
            return np.stack(columns, axis=1)
        distances = ((points[:, None, :] - self.points_[None, :, :]) ** 2).sum(axis=2)
        return np.asarray(self.y_[np.argmin(distances, axis=1)], dtype=float)


@dataclass(frozen=True)
class ModelMetadata:
    """What a model file says about itself.

    Attributes:
        kind: ``mlp``, ``gp`` or ``interp``.
        seed: Seed of the fit.
        target_space: ``linear`` or ``log`` (targets before the [0, 1] scaling).
        features: Input names: ``r_o`` first, then the scenario fields of a family table
            (``("r_o",)`` for a single-scenario table).
        targets: Output names, ``("k1", "k2")``.
        dataset_sha256: SHA-256 of the canonical training table (:func:`dataset_sha256`).
        dataset_rows: Rows of the training table.
        r_o_values: Distinct radii of the training table [m].
        gain_range: (κ_min, κ_max) of the sweep grid; predictions are clipped to it.
        versions: Package versions at training time.
        created_at: UTC time stamp (ISO 8601).
        dataset_path: Where the training table was read from, if known.
        scenario_hash: Hash of the scenario the training runs were simulated with ("" when
            the model was trained without one: ``train`` without ``--db`` or ``--scenario``).
        scenario: That scenario, every field (:meth:`Scenario.as_dict`), or None.
        cv: Leave-one-radius-out summary (:func:`cv_summary`: ``mae_k1, mae_k2, rmse_k1,
            rmse_k2, log_err``, ``coverage`` for ``gp``; with ``train --simulate-cv`` also
            ``good_folds`` and ``score_vs_grid``), or None when not cross-validated (fewer
            than three radii).
        cv_folds: One record per held-out radius (:func:`leave_one_radius_out`), or None.
        cv_simulated: One record per simulated fold (``cbfsweep.pipeline.validate.simulated_cv``),
            or None without ``--simulate-cv``.
        feature_ranges: (min, max) of every feature over the training table; None in a
            version-2 file (r_o only: :attr:`ranges` derives it from ``r_o_values``).
        loso: Leave-one-scenario-out summary (``train --loso``:
            :func:`cbfsweep.pipeline.validate.leave_one_scenario_out`), or None.
        loso_folds: One record per held-out scenario point and radius, or None.
        top_ranks: The model was fitted on the rows of rank ≤ it only; None: on every row.
    """

    kind: str
    seed: int
    target_space: str
    features: tuple[str, ...]
    targets: tuple[str, ...]
    dataset_sha256: str
    dataset_rows: int
    r_o_values: tuple[float, ...]
    gain_range: tuple[float, float]
    versions: dict[str, str] = field(default_factory=dict)
    created_at: str = ""
    dataset_path: str = ""
    scenario_hash: str = ""
    scenario: dict[str, Any] | None = None
    cv: dict[str, float] | None = None
    cv_folds: list[dict[str, Any]] | None = None
    cv_simulated: list[dict[str, Any]] | None = None
    feature_ranges: dict[str, tuple[float, float]] | None = None
    loso: dict[str, float] | None = None
    loso_folds: list[dict[str, Any]] | None = None
    top_ranks: int | None = None

    def __post_init__(self) -> None:
        if not self.features or self.features[0] != RADIUS_FEATURE:
            raise ModelError(f"a model's first feature must be r_o, got {list(self.features)}")
        if len(set(self.features)) != len(self.features):
            raise ModelError(f"a model's features must be distinct, got {list(self.features)}")
        if self.feature_ranges is not None:
            if set(self.feature_ranges) != set(self.features):
                raise ModelError(
                    f"the model's feature ranges name {sorted(self.feature_ranges)}, "
                    f"its features are {list(self.features)}"
                )
            for name, (lo, hi) in self.feature_ranges.items():
                if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                    raise ModelError(f"feature {name}: range must be finite, min ≤ max")
        if self.kind not in MODEL_KINDS:
            raise ModelError(
                f"model kind must be one of {', '.join(MODEL_KINDS)}, got {self.kind!r}"
            )
        if self.target_space not in TARGET_SPACES:
            raise ModelError(
                f"target space must be one of {', '.join(TARGET_SPACES)}, got {self.target_space!r}"
            )
        if not self.r_o_values:
            raise ModelError("a model must have been trained on at least one radius")
        lo, hi = self.gain_range
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ModelError(f"gain range must satisfy 0 < min ≤ max, got {self.gain_range}")
        if self.scenario is not None:
            try:
                trained = scenario_from_dict(dict(self.scenario), source="the model's scenario")
            except (ConfigError, TypeError, ValueError) as exc:
                raise ModelError(str(exc)) from None
            if scenario_hash(trained) != self.scenario_hash:
                raise ModelError(
                    f"the model's scenario has hash {scenario_hash(trained)}, "
                    f"not the {self.scenario_hash!r} it records"
                )

    @property
    def trained_scenario(self) -> Scenario | None:
        """The scenario of the training runs, or None when the model does not record one."""
        if self.scenario is None:
            return None
        return scenario_from_dict(dict(self.scenario), source="the model's scenario")

    @property
    def r_o_range(self) -> tuple[float, float]:
        """(min, max) of the trained radii [m]."""
        return min(self.r_o_values), max(self.r_o_values)

    @property
    def ranges(self) -> dict[str, tuple[float, float]]:
        """(min, max) of every feature over the training table, in feature order."""
        if self.feature_ranges is None:
            return {RADIUS_FEATURE: self.r_o_range}
        return {name: self.feature_ranges[name] for name in self.features}

    @property
    def scenario_features(self) -> tuple[str, ...]:
        """The features read from a scenario (every feature but r_o)."""
        return self.features[1:]

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists), with ``r_o_range``."""
        out = asdict(self)
        for key in ("features", "targets", "r_o_values", "gain_range"):
            out[key] = list(out[key])
        if self.feature_ranges is not None:
            out["feature_ranges"] = {k: list(v) for k, v in self.feature_ranges.items()}
        out["r_o_range"] = list(self.r_o_range)
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ModelMetadata:
        """Inverse of :meth:`as_dict` (also of a version-2 file's metadata, without ranges)."""
        values = {k: v for k, v in values.items() if k != "r_o_range"}
        try:
            ranges = values.get("feature_ranges")
            return cls(
                **{
                    **values,
                    "features": tuple(values["features"]),
                    "targets": tuple(values["targets"]),
                    "r_o_values": tuple(float(r) for r in values["r_o_values"]),
                    "gain_range": (float(values["gain_range"][0]), float(values["gain_range"][1])),
                    "feature_ranges": None
                    if ranges is None
                    else {str(k): (float(v[0]), float(v[1])) for k, v in ranges.items()},
                }
            )
        except (KeyError, TypeError, IndexError, ValueError, AttributeError) as exc:
            raise ModelError(f"the model's metadata is incomplete or malformed: {exc}") from None


@dataclass(frozen=True)
class GainPrediction:
    """The gains a model proposes for one radius.

    Attributes:
        r_o: Obstacle radius [m].
        k1: κ1 [1/s²] after clipping to the grid's gain range.
        k2: κ2 [1/s] after clipping.
        raw_k1: κ1 as the model predicted it (may be outside the range, or ±inf).
        raw_k2: κ2 as predicted.
        k1_interval: 95 % predictive interval of κ1 (``gp`` only), clipped to the gain range.
        k2_interval: Same for κ2.
        clipped: Names of the gains that were clipped (``k1``, ``k2``).
        extrapolated: r_o or another feature is outside its trained range.
        features: The scenario features the prediction was made at (empty for a model of
            r_o alone).
        out_of_range: Names of the features (r_o included) outside their trained range.
    """

    r_o: float
    k1: float
    k2: float
    raw_k1: float
    raw_k2: float
    k1_interval: tuple[float, float] | None
    k2_interval: tuple[float, float] | None
    clipped: tuple[str, ...]
    extrapolated: bool
    features: dict[str, float] = field(default_factory=dict)
    out_of_range: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict."""
        out = asdict(self)
        out["clipped"] = list(self.clipped)
        out["out_of_range"] = list(self.out_of_range)
        for key in ("k1_interval", "k2_interval"):
            if out[key] is not None:
                out[key] = list(out[key])
        return out


def _target_transformer(target_space: str) -> Pipeline:
    steps: list[tuple[str, Any]] = []
    if target_space == "log":
        steps.append(("log", FunctionTransformer(np.log, np.exp, check_inverse=False)))
    steps.append(("unit", MinMaxScaler(feature_range=(0.0, 1.0))))
    return Pipeline(steps)


def build_estimator(
    kind: str, seed: int = 0, target_space: str = "linear", n_features: int = 1
) -> Any:
    """An unfitted estimator of the given kind for ``n_features`` inputs (module docstring).

    With one input the estimator is the paper-table one unchanged; with several, the GP's RBF
    has one length scale per (standardised) input.
    """
    if kind not in MODEL_KINDS:
        raise ConfigError(f"model must be one of {', '.join(MODEL_KINDS)}, got {kind!r}")
    if target_space not in TARGET_SPACES:
        raise ConfigError(
            f"target space must be one of {', '.join(TARGET_SPACES)}, got {target_space!r}"
        )
    model: Any
    if kind == "mlp":
        model = MLPRegressor(
            hidden_layer_sizes=MLP_HIDDEN,
            activation="tanh",
            solver="lbfgs",
            alpha=MLP_ALPHA,
            max_iter=5000,
            random_state=seed,
        )
    elif kind == "gp":
        length_scale: float | Array = 1.0 if n_features == 1 else np.ones(n_features)
        kernel = ConstantKernel(0.1, (1e-3, 1e2)) * RBF(length_scale, (5e-2, 1e2)) + WhiteKernel(
            1e-2, (1e-6, 1.0)
        )
        model = GaussianProcessRegressor(
            kernel=kernel, normalize_y=True, n_restarts_optimizer=4, random_state=seed
        )
    else:
        model = BestGainInterpolator()
    return TransformedTargetRegressor(
        regressor=Pipeline([("scale", StandardScaler()), ("model", model)]),
        transformer=_target_transformer(target_space),
        check_inverse=False,
    )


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


def _fit(estimator: Any, X: Array, y: Array) -> Any:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        estimator.fit(X, y)
    for warning in caught:
        if issubclass(warning.category, ConvergenceWarning):
            logger.debug("fit: %s", warning.message)
    return estimator


def package_versions() -> dict[str, str]:
    """Versions of the packages a model file depends on."""
    out = {"python": platform.python_version(), "cbfsweep": __version__}
    for name in ("numpy", "scipy", "scikit-learn", "pandas", "joblib", "skops"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "missing"
    return out


def _plain_records(frame: pd.DataFrame | None) -> list[dict[str, Any]] | None:
    """Rows of a frame as dicts of plain Python values (JSON-able), or None."""
    if frame is None:
        return None
    return [
        {str(k): (v.item() if hasattr(v, "item") else v) for k, v in row.items()}
        for row in frame.to_dict(orient="records")
    ]


class GainModel:
    """A fitted gain-prediction model and its metadata.

    Args:
        estimator: A fitted estimator from :func:`build_estimator`.
        metadata: What it was trained on.
    """

    def __init__(self, estimator: Any, metadata: ModelMetadata) -> None:
        self.estimator = estimator
        self.metadata = metadata

    @property
    def kind(self) -> str:
        """``mlp``, ``gp`` or ``interp``."""
        return self.metadata.kind

    @property
    def features(self) -> tuple[str, ...]:
        """The model's inputs, r_o first."""
        return self.metadata.features

    def with_cv(
        self,
        summary: dict[str, float] | None,
        folds: pd.DataFrame | None,
        simulated: pd.DataFrame | None = None,
    ) -> GainModel:
        """The same model whose metadata also carries its cross-validation figures."""
        metadata = replace(
            self.metadata,
            cv=None if summary is None else dict(summary),
            cv_folds=_plain_records(folds),
            cv_simulated=_plain_records(simulated),
        )
        return GainModel(self.estimator, metadata)

    def with_loso(self, summary: dict[str, float] | None, folds: pd.DataFrame | None) -> GainModel:
        """The same model whose metadata also carries its leave-one-scenario-out figures."""
        metadata = replace(
            self.metadata,
            loso=None if summary is None else dict(summary),
            loso_folds=_plain_records(folds),
        )
        return GainModel(self.estimator, metadata)

    def features_of(
        self, scenario: Scenario | None, source: str = "{scenario_file}"
    ) -> dict[str, float]:
        """The model's scenario features (every feature but r_o) read from ``scenario``.

        Raises:
            ConfigError: The model has scenario features and no scenario is given, or one is
                not a numeric scenario field.
        """
        names = self.metadata.scenario_features
        if not names:
            return {}
        if scenario is None:
            raise ConfigError(
                f"the model learned the feature(s) {', '.join(names)} besides r_o: give "
                f"{source} FILE, a scenario TOML whose fields give them",
                inputs=("scenario_hash", "scenario_file"),
            )
        return scenario_feature_values(scenario, names)

    def scenario_for(
        self, given: Scenario | None = None, source: str = "{scenario_file}"
    ) -> Scenario:
        """The scenario to run the model's gains in: its own, unless ``given`` (the same).

        A model of r_o alone (not a scenario field) is valid only for the obstacle placement,
        path, robot and controller it was trained with, so a ``given`` scenario that differs
        from the recorded one in any field is refused. A family model records one scenario of
        its family and learned some of its fields (:attr:`features`): ``given`` may differ in
        those, and only in those. A model that records no scenario runs in ``given``, or the
        default scenario with a warning.

        Raises:
            ConfigError: ``given`` differs from the model's scenario; the message names the
                fields.
        """
        trained = self.metadata.trained_scenario
        if trained is None:
            if given is None:
                logger.warning(
                    "the model records no scenario (it was trained without a database or a "
                    "scenario file): assuming the default scenario"
                )
                return Scenario()
            return given
        if given is None:
            return trained
        differences = unlearned_differences(given, trained, self.metadata.features)
        if differences:
            fields = ", ".join(
                f"{name} ({mine!r}, trained with {theirs!r})"
                for name, (mine, theirs) in differences.items()
            )
            raise ConfigError(
                f"{source} differs from the scenario the model was trained on "
                f"({self.metadata.scenario_hash}) in fields it did not learn: {fields}; "
                "the model is valid only for its own scenario (omit the option to use it)",
                inputs=("scenario_hash", "scenario_file"),
            )
        return given

    def predict_raw(self, X: Array) -> tuple[Array, Array | None, Array | None]:
        """Unclipped predictions at inputs X, shape (n, d) in :attr:`features` order -> (n, 2).

        A model of r_o alone also takes the radii [m] as shape (n,).

        Returns:
            (mean, lower, upper): κ1, κ2 per input; the 95 % bounds for ``gp``, else None.

        Raises:
            ConfigError: X does not have one column per feature.
        """
        X = np.asarray(X, dtype=float)
        d = len(self.metadata.features)
        X = X.reshape(-1, 1) if X.ndim == 1 and d == 1 else X
        if X.ndim != 2 or X.shape[1] != d:
            raise ConfigError(
                f"the model takes {d} feature(s) ({', '.join(self.metadata.features)}), "
                f"got inputs of shape {X.shape}"
            )
        with np.errstate(all="ignore"):
            mean = np.asarray(self.estimator.predict(X), dtype=float).reshape(len(X), 2)
            if self.kind != "gp":
                return mean, None, None
            mean_s, std_s = self.estimator.regressor_.predict(X, return_std=True)
            mean_s = np.asarray(mean_s, dtype=float).reshape(len(X), 2)
            std_s = np.asarray(std_s, dtype=float).reshape(len(X), 2)
            transformer = self.estimator.transformer_
            lower = transformer.inverse_transform(mean_s - Z95 * std_s)
            upper = transformer.inverse_transform(mean_s + Z95 * std_s)
        return mean, np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)

    def predict(self, r_o: float, features: Mapping[str, float] | None = None) -> GainPrediction:
        """Gains for one radius (and the scenario ``features``), clipped to the grid's range.

        Warns (logging) for every feature outside its trained range, and still predicts.

        Args:
            r_o: Obstacle radius [m].
            features: Value of every scenario feature of the model (:meth:`features_of`);
                ignored by a model of r_o alone.

        Raises:
            ConfigError: r_o is not a positive finite number; a feature is missing or not
                finite.
            ModelError: The model predicts NaN (it cannot answer).
        """
        if isinstance(r_o, bool) or not isinstance(r_o, (int, float)) or not math.isfinite(r_o):
            raise ConfigError(f"r_o [m] must be a finite number, got {r_o!r}")
        if r_o <= 0:
            raise ConfigError(f"r_o [m] must be positive, got {r_o!r}")
        r_o = float(r_o)
        names = self.metadata.scenario_features
        given = dict(features or {})
        missing = [name for name in names if name not in given]
        if missing:
            raise ConfigError(
                f"the model needs the feature(s) {', '.join(missing)} (it was trained on "
                f"{', '.join(self.metadata.features)}); give a scenario that sets them"
            )
        values = {name: given[name] for name in names}
        for name, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise ConfigError(f"feature {name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ConfigError(f"feature {name} must be finite, got {value!r}")
        values = {name: float(value) for name, value in values.items()}
        mean, lower, upper = self.predict_raw(np.array([[r_o, *values.values()]]))
        raw = mean[0]
        if np.isnan(raw).any():
            raise ModelError(f"the {self.kind} model predicts NaN gains at r_o = {r_o:g} m")
        lo, hi = self.metadata.gain_range
        gains = np.clip(raw, lo, hi)
        clipped = tuple(name for name, a, b in zip(TARGETS, raw, gains, strict=True) if a != b)
        if clipped:
            logger.warning(
                "predicted %s clipped to the grid's gain range [%g, %g]",
                ", ".join(f"{n} = {v:g}" for n, v in zip(TARGETS, raw, strict=True)),
                lo,
                hi,
            )
        out_of_range = []
        for name, value in {RADIUS_FEATURE: r_o, **values}.items():
            lo_f, hi_f = self.metadata.ranges[name]
            if not (lo_f <= value <= hi_f):
                out_of_range.append(name)
                unit = " m" if name == RADIUS_FEATURE else ""
                logger.warning(
                    "%s = %g%s is outside the trained range [%g, %g]%s: the prediction is an "
                    "extrapolation",
                    name,
                    value,
                    unit,
                    lo_f,
                    hi_f,
                    unit,
                )
        extrapolated = bool(out_of_range)
        intervals: list[tuple[float, float] | None] = [None, None]
        if lower is not None and upper is not None:
            for j in range(2):
                a, b = sorted((float(lower[0, j]), float(upper[0, j])))
                intervals[j] = (float(np.clip(a, lo, hi)), float(np.clip(b, lo, hi)))
        return GainPrediction(
            r_o=r_o,
            k1=float(gains[0]),
            k2=float(gains[1]),
            raw_k1=float(raw[0]),
            raw_k2=float(raw[1]),
            k1_interval=intervals[0],
            k2_interval=intervals[1],
            clipped=clipped,
            extrapolated=extrapolated,
            features=values,
            out_of_range=tuple(out_of_range),
        )

    def save(self, path: Path | str) -> Path:
        """Write the model and its metadata as a skops archive (atomically).

        Raises:
            ModelError: The file cannot be written.
        """
        path = Path(path)
        if not path.name or path.is_dir():
            raise ModelError(f"{path}: is a folder; give the model file's name")
        payload = {
            "format": MODEL_FORMAT,
            "format_version": MODEL_FORMAT_VERSION,
            "estimator": self.estimator,
            "metadata": json.dumps(self.metadata.as_dict(), allow_nan=True),
        }
        return write_atomically(
            path, lambda tmp: sio.dump(payload, tmp), error=ModelError, what="the model"
        )

    @classmethod
    def load(cls, path: Path | str) -> GainModel:
        """Read a model file written by :meth:`save`, building only trusted types.

        Raises:
            ModelError: Missing file, a pickle, a file naming an untrusted type, not a
                cbfsweep gain model, corrupt, or another format version.
        """
        path = Path(path)
        head = file_head(
            path, len(_ZIP_MAGIC), error=ModelError, missing="no such model file", what=" the model"
        )
        if head != _ZIP_MAGIC:
            if head.startswith(_PICKLE_MAGICS) or path.suffix.lower() in _PICKLE_SUFFIXES:
                raise ModelError(
                    f"{path}: pickle model files are not loaded because they can run code; "
                    "retrain with cbfsweep train"
                )
            raise ModelError(f"{path}: not a readable cbfsweep gain model (not a skops file)")
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                untrusted = sio.get_untrusted_types(file=path)
                refused = sorted(set(untrusted) - set(TRUSTED_TYPES))
                if refused:
                    raise ModelError(
                        f"{path}: the model file holds types that are not trusted, so it is not "
                        f"loaded: {', '.join(refused)}"
                    )
                payload = sio.load(path, trusted=list(untrusted))
        except ModelError:
            raise
        except Exception as exc:  # a corrupt or foreign archive raises anything
            raise ModelError(
                f"{path}: not a readable cbfsweep gain model ({type(exc).__name__}: {exc})"
            ) from None
        if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
            raise ModelError(f"{path}: not a cbfsweep gain model (no '{MODEL_FORMAT}' header)")
        if payload.get("format_version") not in READABLE_FORMAT_VERSIONS:
            raise ModelError(
                f"{path}: model format version {payload.get('format_version')!r}, "
                f"this cbfsweep reads versions "
                f"{', '.join(map(str, READABLE_FORMAT_VERSIONS))}"
            )
        text = payload.get("metadata") or "{}"
        source = f"{path}: the model's metadata"
        if not isinstance(text, str | bytes):
            raise ModelError(f"{source} is not JSON text")
        values = parse_json(text, source=source, error=ModelError)
        check_shape(values, METADATA_SHAPE, source=source, error=ModelError)
        try:
            metadata = ModelMetadata.from_dict(values)
        except ModelError as exc:
            raise ModelError(f"{path}: {exc}") from None
        for warning in caught:
            logger.warning("%s: %s", path, warning.message)
        estimator = payload.get("estimator")
        if not hasattr(estimator, "predict"):
            raise ModelError(f"{path}: the model file holds no estimator")
        return cls(estimator, metadata)


def fit_model(
    table: pd.DataFrame,
    kind: str = "mlp",
    seed: int = 0,
    target_space: str = "linear",
    gain_range: tuple[float, float] = PAPER_GAIN_RANGE,
    dataset_path: str = "",
    scenario: Scenario | None = None,
    features: Sequence[str] | None = None,
    top_ranks: int | None = None,
) -> GainModel:
    """Fit a model of ``kind`` on a training table (columns r_o, features, k1, k2, score, rank).

    ``features``: the inputs, r_o first; by default :func:`table_features` (every scenario
    feature column of the table). ``scenario`` is the scenario the table's runs were simulated
    with (for a family table, one of its points); the model records it, and is valid only for
    it, up to its learned features (:meth:`GainModel.scenario_for`). ``top_ranks``: fit on the
    rows of rank ≤ it only (None: every row, the paper's).

    Raises:
        ConfigError: Invalid table, kind, target space or top_ranks; fewer than two radii for
            ``mlp``/``gp``.
    """
    if top_ranks is not None and (
        isinstance(top_ranks, bool) or not isinstance(top_ranks, int) or top_ranks < 1
    ):
        raise ConfigError(f"top ranks must be a positive integer, got {top_ranks!r}")
    features = tuple(features) if features is not None else table_features(table)
    if not features or features[0] != RADIUS_FEATURE:
        raise ConfigError(f"the first feature must be r_o, got {list(features)}")
    unknown = [name for name in features[1:] if not is_scenario_feature(name)]
    if unknown:
        raise ConfigError(
            f"the feature(s) {', '.join(unknown)} are not scenario features, so predict could "
            "not read them from a scenario; a feature is a numeric scenario field (t_move), a "
            "vector component (obstacle_offset_x) or an obstacle's field (obstacle1_phase, "
            "obstacle1_velocity_x)"
        )
    sha = dataset_sha256(table)
    table = feature_table(table, features)
    radii = tuple(float(r) for r in np.unique(table["r_o"].to_numpy(float)))
    if kind != "interp" and len(radii) < 2:
        raise ConfigError(f"a {kind} model needs at least two radii, the table has {len(radii)}")
    estimator = build_estimator(kind, seed, target_space, len(features))
    fitted_rows = table if top_ranks is None else table[table["rank"] <= top_ranks]
    X, y = training_rows(fitted_rows, kind, features)
    _fit(estimator, X, y)
    ranges = {name: (float(table[name].min()), float(table[name].max())) for name in features}
    metadata = ModelMetadata(
        kind=kind,
        seed=int(seed),
        target_space=target_space,
        features=features,
        targets=TARGETS,
        dataset_sha256=sha,
        dataset_rows=len(table),
        r_o_values=radii,
        gain_range=(float(gain_range[0]), float(gain_range[1])),
        versions=package_versions(),
        created_at=datetime.now(UTC).isoformat(timespec="seconds"),
        dataset_path=dataset_path,
        scenario_hash=scenario_hash(scenario) if scenario is not None else "",
        scenario=scenario.as_dict() if scenario is not None else None,
        feature_ranges=ranges,
        top_ranks=top_ranks,
    )
    return GainModel(estimator, metadata)


#: Most radii one list may hold (each held-out radius of ``validate`` costs a local grid of
#: runs; the paper has 9 radii).
MAX_RADII = 1_000


def parse_radii(text: str | Sequence[float]) -> tuple[float, ...]:
    """Radii from ``"0.12,0.35"`` or a sequence; every one positive and finite [m], distinct,
    at most :data:`MAX_RADII`.

    Raises:
        ConfigError: No radius, an empty entry (``"0.1,,0.2"``), non-numeric, non-finite or
            non-positive entries, a radius given twice, or more than :data:`MAX_RADII`.
    """
    items: list[Any] = (
        [part.strip() for part in text.split(",")] if isinstance(text, str) else list(text)
    )
    if not items or items == [""]:
        raise ConfigError(
            "give at least one radius, e.g. {radii} 0.12,0.35", field="radii", value=text
        )
    if len(items) > MAX_RADII:
        raise ConfigError(f"{len(items)} radii given, at most {MAX_RADII}")
    radii: list[float] = []
    for index, item in enumerate(items, 1):
        if item == "":
            raise ConfigError(f"radius {index} of {text!r} is empty")
        try:
            value = float(item)
        except (TypeError, ValueError):
            raise ConfigError(f"radius {item!r} is not a number") from None
        if not math.isfinite(value) or value <= 0:
            raise ConfigError(f"radii [m] must be positive and finite, got {item!r}")
        if value in radii:
            raise ConfigError(f"radius {value:g} m is given twice in {text!r}")
        radii.append(value)
    return tuple(radii)


__all__ = [
    "FEATURES",
    "MAX_RADII",
    "MODEL_KINDS",
    "MODEL_SUFFIX",
    "PAPER_GAIN_RANGE",
    "RADIUS_FEATURE",
    "READABLE_FORMAT_VERSIONS",
    "TARGET_SPACES",
    "TRUSTED_TYPES",
    "BestGainInterpolator",
    "GainModel",
    "GainPrediction",
    "ModelMetadata",
    "build_estimator",
    "feature_table",
    "fit_model",
    "is_scenario_feature",
    "parse_radii",
    "scenario_feature_values",
    "table_features",
    "unlearned_differences",
]
