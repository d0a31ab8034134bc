"""Leave-one-radius-out cross-validation of a gain model of r_o alone (``train``'s folds).

Each fold refits the model (:func:`cbfsweep.pipeline.surrogate.fit_model`) without one radius
and predicts it; :func:`cv_summary` averages the folds. A family table is cross-validated by
leaving scenario points out (:func:`cbfsweep.pipeline.loso.leave_one_scenario_out`). Both refit
the model a :class:`FitSettings` names.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from ..exceptions import ConfigError
from .dataset import validate_dataset
from .estimators import FitSettings
from .surrogate import FEATURES, TARGETS, fit_model, table_features


def leave_one_radius_out(
    table: pd.DataFrame,
    kind: str = "mlp",
    seed: int = 0,
    target_space: str = "linear",
    top_ranks: int | None = None,
) -> pd.DataFrame:
    """Leave-one-radius-out cross-validation of a model of r_o alone: refit without each
    radius, predict it. (A family table is cross-validated by leaving scenario points out:
    :func:`cbfsweep.pipeline.loso.leave_one_scenario_out`.)

    Returns:
        One row per held-out radius: ``r_o``, the prediction ``k1, k2`` (unclipped), the held-out
        best gains ``best_k1, best_k2`` (rank 1), ``abs_err_k1/k2`` against them, ``rmse_k1/k2``
        against every held-out top-k row, ``log_err`` = mean |log(pred/best)| over both gains,
        and for ``gp`` whether the 95 % interval covers the best gains (``covered``).
    """
    if table_features(table) != FEATURES:
        raise ConfigError(
            "leave-one-radius-out takes a table of r_o alone; this one has the features "
            f"{', '.join(table_features(table))} (leave scenario points out: train {{loso}})",
            inputs=("loso",),
        )
    table = validate_dataset(table)
    radii = np.unique(table["r_o"].to_numpy(float))
    if len(radii) < 3:
        raise ConfigError(
            f"cross-validation needs at least three radii, the table has {len(radii)}"
        )
    rows = []
    for r_o in radii:
        train = table[table["r_o"] != r_o]
        test = table[table["r_o"] == r_o]
        fit = FitSettings(kind, seed, target_space, top_ranks)
        model = fit_model(train, fit, features=FEATURES)
        mean, lower, upper = model.predict_raw(np.array([r_o]))
        pred = mean[0]
        best = test.loc[test["rank"].idxmin(), list(TARGETS)].to_numpy(float)
        held = test[list(TARGETS)].to_numpy(float)
        with np.errstate(all="ignore"):
            log_err = float(np.mean(np.abs(np.log(np.where(pred > 0, pred, np.nan) / best))))
        row: dict[str, Any] = {
            "r_o": float(r_o),
            "k1": float(pred[0]),
            "k2": float(pred[1]),
            "best_k1": float(best[0]),
            "best_k2": float(best[1]),
            "abs_err_k1": float(abs(pred[0] - best[0])),
            "abs_err_k2": float(abs(pred[1] - best[1])),
            "rmse_k1": float(np.sqrt(np.mean((held[:, 0] - pred[0]) ** 2))),
            "rmse_k2": float(np.sqrt(np.mean((held[:, 1] - pred[1]) ** 2))),
            "log_err": log_err,
        }
        if lower is not None and upper is not None:
            row["covered"] = bool(np.all((lower[0] <= best) & (best <= upper[0])))
        rows.append(row)
    return pd.DataFrame(rows)


def cv_summary(folds: pd.DataFrame) -> dict[str, float]:
    """Mean absolute error against the best gains, mean RMSE and mean log error of the folds."""
    out = {
        "mae_k1": float(folds["abs_err_k1"].mean()),
        "mae_k2": float(folds["abs_err_k2"].mean()),
        "rmse_k1": float(folds["rmse_k1"].mean()),
        "rmse_k2": float(folds["rmse_k2"].mean()),
        "log_err": float(folds["log_err"].mean()),
    }
    if "covered" in folds:
        out["coverage"] = float(folds["covered"].mean())
    return out


__all__ = ["FitSettings", "cv_summary", "leave_one_radius_out"]
