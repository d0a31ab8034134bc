"""The three estimators of a gain model, unfitted, and how they are fitted.

Each is one ``TransformedTargetRegressor(Pipeline(StandardScaler, model), target scaling)``, so
every input is standardised before the model sees it (the kinds:
:mod:`cbfsweep.pipeline.surrogate`).
:class:`BestGainInterpolator` is the baseline ``interp``; its class path is written into every
model file that holds one, so it is ``cbfsweep.pipeline.surrogate.BestGainInterpolator`` (its
``__module__``; :mod:`~cbfsweep.pipeline.surrogate` re-exports it), as in every file written
before this module existed.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.compose import TransformedTargetRegressor
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import FunctionTransformer, MinMaxScaler, StandardScaler

from ..exceptions import ConfigError

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]

MODEL_KINDS = ("mlp", "gp", "interp")
TARGET_SPACES = ("linear", "log")
#: κ range of the paper grid [1, 100]: predictions are clipped to it when no other is given.
PAPER_GAIN_RANGE = (1.0, 100.0)


@dataclass(frozen=True)
class FitSettings:
    """The model a fit makes (:func:`~cbfsweep.pipeline.surrogate.fit_model`'s settings, and
    those of a training's cross-validation folds).

    Attributes:
        kind: ``mlp`` (the paper's network), ``gp`` or ``interp``.
        seed: Seed of the fit.
        target_space: ``linear`` or ``log``: the targets before their [0, 1] scaling.
        top_ranks: Fit on the rows of rank ≤ this of each (point, r_o) only (None: every row).
    """

    kind: str = "mlp"
    seed: int = 0
    target_space: str = "linear"
    top_ranks: int | None = None


#: Hidden layers of the MLP (our choice; two small tanh layers suffice for a 1-D input).
MLP_HIDDEN = (10, 10)
#: L2 penalty of the MLP. Chosen among 1e-3, 0.1 and 1 by simulated leave-one-radius-out CV on
#: the paper sweep: the top-5 table mixes two clusters of gains per radius, and the weaker
#: penalties fit wiggles between them whose gains collide at a held-out radius (docs/scoring.md).
MLP_ALPHA = 1.0
#: z of the two-sided 95 % interval of a normal distribution.
Z95 = 1.959963984540054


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


#: The class path model files hold (see the module docstring).
BestGainInterpolator.__module__ = "cbfsweep.pipeline.surrogate"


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


def fit_estimator(estimator: Any, X: Array, y: Array) -> Any:
    """Fit ``estimator`` on X (n, d), y (n, 2); a convergence warning goes to the debug log."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        estimator.fit(X, y)
    for warning in caught:
        if issubclass(warning.category, ConvergenceWarning):
            logger.debug("fit: %s", warning.message)
    return estimator


__all__ = [
    "MLP_ALPHA",
    "MLP_HIDDEN",
    "MODEL_KINDS",
    "PAPER_GAIN_RANGE",
    "TARGET_SPACES",
    "Z95",
    "BestGainInterpolator",
    "FitSettings",
    "build_estimator",
    "fit_estimator",
]
