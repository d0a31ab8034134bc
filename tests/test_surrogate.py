"""The gain-prediction models: determinism, round trip, interpolation, clipping, bad files."""

from __future__ import annotations

import logging
import pickle
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import skops.io as sio

from cbfsweep.exceptions import ConfigError, ModelError
from cbfsweep.pipeline.cross_validation import cv_summary, leave_one_radius_out
from cbfsweep.pipeline.surrogate import (
    MODEL_KINDS,
    FitSettings,
    GainModel,
    ModelMetadata,
    fit_model,
    parse_radii,
)

RADII = (0.05, 0.1, 0.2, 0.3, 0.4, 0.6)


def _table(seed: int = 0) -> pd.DataFrame:
    """Top-5 gains growing with r_o, with some spread (a stand-in for the paper's Table 1)."""
    rng = np.random.default_rng(seed)
    rows = []
    for r_o in RADII:
        for rank in range(1, 6):
            rows.append(
                {
                    "r_o": r_o,
                    "k1": 10 + 60 * r_o + rng.normal(0, 2),
                    "k2": 5 + 80 * r_o + rng.normal(0, 2),
                    "score": 1 - 0.02 * rank,
                    "rank": rank,
                }
            )
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def table() -> pd.DataFrame:
    return _table()


@pytest.fixture(scope="module")
def models(table: pd.DataFrame) -> dict[str, GainModel]:
    return {kind: fit_model(table, FitSettings(kind, seed=3)) for kind in MODEL_KINDS}


QUERY = np.array([0.07, 0.15, 0.35, 0.5])


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_save_load_gives_the_same_predictions(models, kind: str, tmp_path: Path):
    model = models[kind]
    path = model.save(tmp_path / f"{kind}.skops")
    loaded = GainModel.load(path)
    # the same weights and the same arithmetic on this machine: bit for bit (tests/precision.py)
    for a, b in zip(model.predict_raw(QUERY), loaded.predict_raw(QUERY), strict=True):
        if a is None:
            assert b is None
        else:
            np.testing.assert_array_equal(a, b)
    assert loaded.metadata == model.metadata
    assert loaded.metadata.r_o_values == RADII and loaded.metadata.targets == ("k1", "k2")


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_the_same_seed_gives_the_same_model(table, models, kind: str):
    again = fit_model(table, FitSettings(kind, seed=3))
    # the same fit twice on this machine: bit for bit; across CPUs see tests/precision.py
    np.testing.assert_array_equal(again.predict_raw(QUERY)[0], models[kind].predict_raw(QUERY)[0])


def test_metadata_records_the_training_table(table, models):
    meta = models["mlp"].metadata
    assert len(meta.dataset_sha256) == 64 and meta.dataset_rows == len(table)
    assert meta.features == ("r_o",) and meta.r_o_range == (0.05, 0.6)
    assert {"scikit-learn", "numpy", "python", "cbfsweep"} <= set(meta.versions)
    shuffled = table.sample(frac=1.0, random_state=1)
    assert fit_model(shuffled, FitSettings("interp")).metadata.dataset_sha256 == meta.dataset_sha256
    mlp = models["mlp"].estimator.regressor_.named_steps["model"]
    assert mlp.activation == "tanh"


def test_scaled_targets_lie_in_the_unit_interval(table, models):
    transformer = models["mlp"].estimator.transformer_
    scaled = transformer.transform(table[["k1", "k2"]].to_numpy())
    assert scaled.min() == pytest.approx(0.0) and scaled.max() == pytest.approx(1.0)


def test_interp_reproduces_the_best_gains_and_holds_them_outside(table, models):
    model = models["interp"]
    best = table[table["rank"] == 1].set_index("r_o")
    mean = model.predict_raw(np.array(RADII))[0]
    np.testing.assert_allclose(mean, best[["k1", "k2"]].to_numpy(), rtol=1e-12)
    mid = model.predict_raw(np.array([0.15]))[0][0]
    np.testing.assert_allclose(mid, (best.loc[0.1, ["k1", "k2"]] + best.loc[0.2, ["k1", "k2"]]) / 2)
    edge = model.predict_raw(np.array([0.01, 1.0]))[0]
    np.testing.assert_allclose(edge, best.loc[[0.05, 0.6], ["k1", "k2"]].to_numpy())


def test_gp_interval_brackets_its_mean(models):
    mean, lower, upper = models["gp"].predict_raw(QUERY)
    assert lower is not None and upper is not None
    assert np.all(lower < mean) and np.all(mean < upper)
    prediction = models["gp"].predict(0.35)
    assert prediction.k1_interval is not None and prediction.k2_interval is not None
    assert prediction.k1_interval[0] < prediction.k1 < prediction.k1_interval[1]


def test_mlp_fits_the_trend(table, models):
    mean = models["mlp"].predict_raw(np.array([0.1, 0.4]))[0]
    assert mean[1, 0] > mean[0, 0] and mean[1, 1] > mean[0, 1]
    residual = models["mlp"].predict_raw(table["r_o"].to_numpy())[0] - table[["k1", "k2"]]
    assert np.sqrt((residual.to_numpy() ** 2).mean()) < 5.0


class _Constant:
    """An 'estimator' that always predicts the same gains."""

    def __init__(self, k1: float, k2: float) -> None:
        self.value = np.array([[k1, k2]])

    def predict(self, X):
        return np.repeat(self.value, len(X), axis=0)


def _stub(k1: float, k2: float, gain_range=(1.0, 100.0)) -> GainModel:
    meta = ModelMetadata(
        kind="mlp",
        seed=0,
        target_space="linear",
        features=("r_o",),
        targets=("k1", "k2"),
        dataset_sha256="0" * 64,
        dataset_rows=2,
        r_o_values=(0.1, 0.5),
        gain_range=gain_range,
    )
    return GainModel(_Constant(k1, k2), meta)


def test_non_positive_and_infinite_gains_are_clipped_and_reported(caplog):
    with caplog.at_level(logging.WARNING, logger="cbfsweep"):
        p = _stub(-3.0, np.inf).predict(0.3)
    assert (p.k1, p.k2) == (1.0, 100.0) and p.clipped == ("k1", "k2")
    assert p.raw_k1 == -3.0 and p.raw_k2 == np.inf
    assert "clipped" in caplog.text
    inside = _stub(10.0, 20.0).predict(0.3)
    assert inside.clipped == () and not inside.extrapolated


def test_nan_gains_are_an_error():
    with pytest.raises(ModelError, match="NaN"):
        _stub(np.nan, 10.0).predict(0.3)


def test_extrapolation_warns(caplog):
    with caplog.at_level(logging.WARNING, logger="cbfsweep"):
        p = _stub(10.0, 10.0).predict(0.7)
    assert p.extrapolated and "outside the trained range" in caplog.text


@pytest.mark.parametrize("r_o", [0.0, -0.1, float("nan"), float("inf")])
def test_bad_radius_is_refused(models, r_o: float):
    with pytest.raises(ConfigError, match="r_o"):
        models["interp"].predict(r_o)


def test_loro_has_one_fold_per_radius(table):
    folds = leave_one_radius_out(table, "interp")
    assert folds["r_o"].tolist() == list(RADII)
    best = table[table["rank"] == 1].set_index("r_o")
    # held-out 0.3 is predicted from its neighbours 0.2 and 0.4
    fold = folds.set_index("r_o").loc[0.3]
    assert fold["k1"] == pytest.approx((best.loc[0.2, "k1"] + best.loc[0.4, "k1"]) / 2)
    summary = cv_summary(folds)
    assert summary["mae_k1"] == pytest.approx(folds["abs_err_k1"].mean())
    gp = cv_summary(leave_one_radius_out(table, "gp"))
    assert 0.0 <= gp["coverage"] <= 1.0


def test_log_targets_stay_positive(table):
    model = fit_model(table, FitSettings("mlp", target_space="log"))
    mean = model.predict_raw(np.linspace(0.01, 2.0, 50))[0]
    assert np.all(mean > 0)


def test_too_little_data_is_refused(table):
    with pytest.raises(ConfigError, match="at least two radii"):
        fit_model(table[table["r_o"] == 0.1], FitSettings("mlp"))
    with pytest.raises(ConfigError, match="at least three radii"):
        leave_one_radius_out(table[table["r_o"] < 0.15], "gp")
    with pytest.raises(ConfigError, match="model must be one of"):
        fit_model(table, FitSettings("svm"))


def test_bad_model_files_are_refused(tmp_path: Path):
    with pytest.raises(ModelError, match="no such model file"):
        GainModel.load(tmp_path / "missing.skops")
    garbage = tmp_path / "garbage.skops"
    garbage.write_bytes(b"\x00\x01 definitely not a model")
    with pytest.raises(ModelError, match="not a readable cbfsweep gain model"):
        GainModel.load(garbage)
    foreign = tmp_path / "foreign.skops"
    sio.dump({"weights": [1, 2, 3]}, foreign)
    with pytest.raises(ModelError, match="not a cbfsweep gain model"):
        GainModel.load(foreign)
    truncated = tmp_path / "truncated.skops"
    good = tmp_path / "good.skops"
    fit_model(_table(), FitSettings("interp")).save(good)
    truncated.write_bytes(good.read_bytes()[:40])
    with pytest.raises(ModelError, match="not a readable cbfsweep gain model"):
        GainModel.load(truncated)
    future = tmp_path / "future.skops"
    payload = sio.load(good, trusted=sio.get_untrusted_types(file=good))
    payload["format_version"] = 99
    sio.dump(payload, future)
    with pytest.raises(ModelError, match="format version 99"):
        GainModel.load(future)
    plain = tmp_path / "plain.skops"
    plain.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(ModelError, match="pickle model files are not loaded"):
        GainModel.load(plain)


def test_parse_radii():
    assert parse_radii("0.12, 0.35,0.45") == (0.12, 0.35, 0.45)
    for bad in ("", "0.1,abc", "0.1,-0.2", "0,0.3", "nan"):
        with pytest.raises(ConfigError):
            parse_radii(bad)
