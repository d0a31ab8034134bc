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

A model with one feature is the paper's estimator, fitted on the paper's rows: a family's
features add inputs, never change the single-feature model.

With ``target_space="log"`` the targets are log κ before the [0, 1] scaling (the grid is
roughly logarithmic); the default ``linear`` is the paper's scaling.

The model is spread over four modules, all of whose public names this one re-exports: the
features (:mod:`~cbfsweep.pipeline.model_features`), the estimators
(:mod:`~cbfsweep.pipeline.estimators`), the file format (:mod:`~cbfsweep.pipeline.model_file`)
and, here, the fitted model (:class:`GainModel`, :func:`fit_model`) and the radius lists
(:func:`parse_radii`). Leave-one-radius-out is :mod:`cbfsweep.pipeline.cross_validation`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..core.config import Scenario, scenario_hash
from ..exceptions import ConfigError, ModelError
from .dataset import dataset_sha256
from .estimators import (
    MLP_ALPHA,
    MLP_HIDDEN,
    MODEL_KINDS,
    PAPER_GAIN_RANGE,
    TARGET_SPACES,
    Z95,
    BestGainInterpolator,
    FitSettings,
    build_estimator,
    fit_estimator,
)
from .model_features import (
    FEATURES,
    RADIUS_FEATURE,
    TARGETS,
    feature_table,
    table_features,
    training_rows,
)
from .model_file import (
    METADATA_SHAPE,
    MODEL_FORMAT,
    MODEL_FORMAT_VERSION,
    MODEL_SUFFIX,
    READABLE_FORMAT_VERSIONS,
    TRUSTED_TYPES,
    ModelMetadata,
    package_versions,
    read_model_file,
    write_model_file,
)
from .scenario_features import (
    is_scenario_feature,
    scenario_feature_values,
    unlearned_differences,
)

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]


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
        out_of_range = self._out_of_range({RADIUS_FEATURE: r_o, **values})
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

    def _out_of_range(self, values: Mapping[str, float]) -> list[str]:
        """The names of ``values`` (r_o [m] and the scenario features) outside their trained
        range, each warned about (logging): the prediction there is an extrapolation."""
        out = []
        for name, value in values.items():
            lo, hi = self.metadata.ranges[name]
            if not (lo <= value <= hi):
                out.append(name)
                unit = " m" if name == RADIUS_FEATURE else ""
                logger.warning(
                    "%s = %g%s is outside the trained range [%g, %g]%s: the prediction is an "
                    "extrapolation",
                    *(name, value, unit, lo, hi, unit),
                )
        return out

    def save(self, path: Path | str) -> Path:
        """Write the model and its metadata as a model file (atomically,
        :func:`~cbfsweep.pipeline.model_file.write_model_file`).

        Raises:
            ModelError: The file cannot be written.
        """
        return write_model_file(self.estimator, self.metadata, path)

    @classmethod
    def load(cls, path: Path | str) -> GainModel:
        """Read a model file written by :meth:`save`, building only trusted types
        (:func:`~cbfsweep.pipeline.model_file.read_model_file`).

        Raises:
            ModelError: Missing file, a pickle, a file naming an untrusted type, not a
                cbfsweep gain model, corrupt, or another format version.
        """
        estimator, metadata = read_model_file(path)
        return cls(estimator, metadata)


def fit_model(
    table: pd.DataFrame,
    fit: FitSettings | None = None,
    *,
    gain_range: tuple[float, float] = PAPER_GAIN_RANGE,
    dataset_path: str = "",
    scenario: Scenario | None = None,
    features: Sequence[str] | None = None,
) -> GainModel:
    """Fit the model ``fit`` names on a training table (columns r_o, features, k1, k2, score,
    rank).

    ``fit``: the kind, seed, target space and top ranks (None: the paper's MLP, seed 0, on
    every row). ``gain_range``: the κ range [1] predictions are clipped to. ``features``: the
    inputs, r_o first; by default :func:`table_features` (every scenario feature column of the
    table). ``scenario`` is the scenario the table's runs were simulated with (for a family
    table, one of its points); the model records it, and is valid only for it, up to its
    learned features (:meth:`GainModel.scenario_for`).

    Raises:
        ConfigError: Invalid table, kind, target space or top_ranks; fewer than two radii for
            ``mlp``/``gp``.
    """
    fit = fit if fit is not None else FitSettings()
    kind, seed, target_space, top_ranks = fit.kind, fit.seed, fit.target_space, fit.top_ranks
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
    fit_estimator(estimator, X, y)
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
    "METADATA_SHAPE",
    "MLP_ALPHA",
    "MLP_HIDDEN",
    "MODEL_FORMAT",
    "MODEL_FORMAT_VERSION",
    "MODEL_KINDS",
    "MODEL_SUFFIX",
    "PAPER_GAIN_RANGE",
    "RADIUS_FEATURE",
    "READABLE_FORMAT_VERSIONS",
    "TARGETS",
    "TARGET_SPACES",
    "TRUSTED_TYPES",
    "Z95",
    "BestGainInterpolator",
    "FitSettings",
    "GainModel",
    "GainPrediction",
    "ModelMetadata",
    "build_estimator",
    "feature_table",
    "fit_model",
    "is_scenario_feature",
    "package_versions",
    "parse_radii",
    "scenario_feature_values",
    "table_features",
    "training_rows",
    "unlearned_differences",
]
