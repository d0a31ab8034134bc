"""Features → gains: models of r_o and the scenario fields of a family table.

Physics-free: the tables are synthetic (gains linear in the features, so a fit can be held to
the truth); the old-format files are real version-2 model files written by cbfsweep c18b811.
"""

from __future__ import annotations

import importlib.metadata
import json
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from precision import ACROSS_CPUS, REFIT_ACROSS_CPUS
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import ObstacleSpec, Scenario
from cbfsweep.exceptions import ConfigError, ModelError
from cbfsweep.pipeline.cross_validation import leave_one_radius_out
from cbfsweep.pipeline.surrogate import (
    FEATURES,
    MODEL_FORMAT_VERSION,
    MODEL_KINDS,
    FitSettings,
    GainModel,
    ModelMetadata,
    feature_table,
    fit_model,
    scenario_feature_values,
    table_features,
)

runner = CliRunner()
DATA = Path(__file__).parent / "data"

RADII = (0.1, 0.2, 0.3, 0.4)
PHASES = (0.3, 0.5, 0.7)
T_MOVES = (8.0, 10.0, 12.0)


def _truth(r_o: float, phase: float, t_move: float) -> tuple[float, float]:
    """Gains linear in every feature, increasing in each (κ1 [1/s²], κ2 [1/s])."""
    return 10 + 60 * r_o + 30 * phase + 0.5 * t_move, 4 + 20 * r_o + 5 * phase + 1.0 * t_move


def _family_table() -> pd.DataFrame:
    """Top-3 rows per (phase, t_move, r_o): the truth plus a rank-dependent offset, in the
    columns of a family table (dataset.py: r_o, the features, k1, k2, score, rank,
    scenario_hash)."""
    rows = []
    for phase in PHASES:
        for t_move in T_MOVES:
            for r_o in RADII:
                k1, k2 = _truth(r_o, phase, t_move)
                for rank in (1, 2, 3):
                    rows.append(
                        {
                            "r_o": r_o,
                            "obstacle_phase": phase,
                            "t_move": t_move,
                            "scenario_hash": f"p{phase}-t{t_move}",
                            "k1": k1 + (rank - 2) * 0.5,
                            "k2": k2 - (rank - 2) * 0.5,
                            "score": 1 - 0.05 * rank,
                            "rank": rank,
                        }
                    )
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def table() -> pd.DataFrame:
    return _family_table()


@pytest.fixture(scope="module")
def models(table: pd.DataFrame) -> dict[str, GainModel]:
    return {kind: fit_model(table, FitSettings(kind, seed=1)) for kind in MODEL_KINDS}


def _inputs(table: pd.DataFrame) -> np.ndarray:
    return table[["r_o", "obstacle_phase", "t_move"]].to_numpy(float)


def test_the_features_of_a_family_table_are_its_scenario_columns(table):
    assert table_features(table) == ("r_o", "obstacle_phase", "t_move")
    single = table[["r_o", "obstacle_phase", "k1", "k2", "score", "rank"]]
    assert table_features(single) == FEATURES  # no scenario_hash: not a family table
    vectors = table.rename(columns={"t_move": "obstacle1_velocity_x"})
    assert table_features(vectors) == ("r_o", "obstacle_phase", "obstacle1_velocity_x")
    canonical = feature_table(table.sample(frac=1.0, random_state=2))
    assert list(canonical.columns)[:3] == ["r_o", "obstacle_phase", "t_move"]
    assert set(canonical.columns) == {*table_features(table), "k1", "k2", "score", "rank"} | {
        "scenario_hash"
    }
    assert canonical.equals(feature_table(table))
    with pytest.raises(ConfigError, match=r"t_move has .*missing or non-finite"):
        feature_table(table.assign(t_move=np.where(table.index == 3, np.nan, table["t_move"])))


def test_scenario_features_are_read_from_the_scenario_s_fields():
    moving = Scenario(
        t_move=8.5,
        obstacles=(
            ObstacleSpec(phase=0.42, offset=(0.0, 0.1, 0.0)),
            ObstacleSpec(radius=0.1, centre=(0.5, 0.5, 0.5), velocity=(0.0, -0.2, 0.0)),
        ),
    )
    names = ["t_move", "obstacle0_phase", "obstacle0_offset_y", "obstacle1_velocity_y"]
    assert scenario_feature_values(moving, names) == {
        "t_move": 8.5,
        "obstacle0_phase": 0.42,
        "obstacle0_offset_y": 0.1,
        "obstacle1_velocity_y": -0.2,
    }
    assert scenario_feature_values(Scenario(), ["obstacle_offset_z", "gravity_z"]) == {
        "obstacle_offset_z": 0.0,
        "gravity_z": -9.81,
    }
    with pytest.raises(ConfigError, match="no obstacle 1"):
        scenario_feature_values(Scenario(), ["obstacle1_phase"])
    with pytest.raises(ConfigError, match="does not set it"):
        scenario_feature_values(moving, ["obstacle1_phase"])  # placed by its centre
    with pytest.raises(ConfigError, match="not scenario features"):
        scenario_feature_values(Scenario(), ["ctrl_effort"])


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_a_family_model_records_its_feature_names_and_ranges(models, kind, tmp_path: Path):
    model = models[kind]
    meta = model.metadata
    assert meta.features == ("r_o", "obstacle_phase", "t_move")
    assert meta.ranges == {"r_o": (0.1, 0.4), "obstacle_phase": (0.3, 0.7), "t_move": (8.0, 12.0)}
    loaded = GainModel.load(model.save(tmp_path / f"{kind}.skops"))
    assert loaded.metadata == meta and loaded.metadata.ranges == meta.ranges
    query = np.array([[0.25, 0.42, 8.5], [0.15, 0.6, 11.0]])
    # the same weights and the same arithmetic on this machine: bit for bit (tests/precision.py)
    for a, b in zip(model.predict_raw(query), loaded.predict_raw(query), strict=True):
        if a is None:
            assert b is None
        else:
            np.testing.assert_array_equal(a, b)
    with pytest.raises(ConfigError, match="takes 3 feature"):
        model.predict_raw(np.array([0.2, 0.3]))


def test_the_mlp_and_gp_fit_the_training_points_and_follow_the_trend(table, models):
    truth = np.array([_truth(*x) for x in _inputs(table)])
    for kind in ("mlp", "gp"):
        mean = models[kind].predict_raw(_inputs(table))[0]
        rmse = np.sqrt(((mean - truth) ** 2).mean(axis=0))
        assert np.all(rmse < 1.5), (kind, rmse)  # κ spans 20–60: a fit, not a constant
    # monotone along each feature, as the truth is
    for column, values in ((1, np.linspace(0.3, 0.7, 5)), (2, np.linspace(8.0, 12.0, 5))):
        X = np.tile([0.25, 0.5, 10.0], (len(values), 1))
        X[:, column] = values
        for kind in ("mlp", "gp"):
            mean = models[kind].predict_raw(X)[0]
            assert np.all(np.diff(mean[:, 0]) > 0) and np.all(np.diff(mean[:, 1]) > 0), kind


def test_the_gp_interval_brackets_its_mean_and_the_truth(models):
    X = np.array([[0.25, 0.42, 8.5], [0.35, 0.6, 11.0]])
    mean, lower, upper = models["gp"].predict_raw(X)
    assert lower is not None and upper is not None
    assert np.all(lower < mean) and np.all(mean < upper)
    truth = np.array([_truth(*x) for x in X])
    assert np.all(lower <= truth) and np.all(truth <= upper)


def test_interp_is_the_best_gains_of_the_nearest_training_point(table, models):
    model = models["interp"]
    best = table[table["rank"] == 1]
    np.testing.assert_allclose(
        model.predict_raw(_inputs(best))[0], best[["k1", "k2"]].to_numpy(), rtol=1e-12
    )
    # (0.21, 0.36, 9.4) is nearest to (0.2, 0.3, 10) in standardised features
    nearest = best[(best.r_o == 0.2) & (best.obstacle_phase == 0.3) & (best.t_move == 10.0)]
    np.testing.assert_allclose(
        model.predict_raw(np.array([[0.21, 0.36, 9.4]]))[0][0],
        nearest[["k1", "k2"]].to_numpy()[0],
    )


def test_a_feature_outside_its_trained_range_warns_and_still_predicts(models, caplog):
    model = models["mlp"]
    with caplog.at_level(logging.WARNING, logger="cbfsweep.pipeline.surrogate"):
        inside = model.predict(0.25, {"obstacle_phase": 0.42, "t_move": 8.5})
    assert not caplog.records and not inside.extrapolated and inside.out_of_range == ()
    with caplog.at_level(logging.WARNING, logger="cbfsweep.pipeline.surrogate"):
        outside = model.predict(0.25, {"obstacle_phase": 0.9, "t_move": 8.5})
    assert outside.extrapolated and outside.out_of_range == ("obstacle_phase",)
    assert any(
        "obstacle_phase = 0.9 is outside the trained range [0.3, 0.7]" in r.getMessage()
        for r in caplog.records
    )
    assert outside.features == {"obstacle_phase": 0.9, "t_move": 8.5}
    assert outside.k1 > inside.k1  # κ1 grows with the phase, and still does beyond it


def test_a_missing_feature_is_refused(models):
    with pytest.raises(ConfigError, match=r"needs the feature.* t_move"):
        models["mlp"].predict(0.25, {"obstacle_phase": 0.5})
    with pytest.raises(ConfigError, match="give scenario_file FILE"):
        models["mlp"].features_of(None)
    with pytest.raises(ConfigError, match="must be finite"):
        models["mlp"].predict(0.25, {"obstacle_phase": float("nan"), "t_move": 8.0})


def test_a_family_model_runs_in_scenarios_that_differ_only_in_its_features(table):
    model = fit_model(
        table, FitSettings("interp"), scenario=Scenario(obstacle_phase=0.3, t_move=8.0)
    )
    given = Scenario(obstacle_phase=0.42, t_move=8.5)
    assert model.scenario_for(given) == given
    assert model.features_of(given) == {"obstacle_phase": 0.42, "t_move": 8.5}
    with pytest.raises(ConfigError, match=r"fields it did not learn: kp"):
        model.scenario_for(given.replace(kp=90.0))
    with pytest.raises(ConfigError, match=r"obstacle_offset"):
        model.scenario_for(given.replace(obstacle_offset=[0.0, 0.05, 0.0]))


def test_leave_one_radius_out_refuses_a_family_table(table):
    with pytest.raises(ConfigError, match="leave scenario points out: train loso"):
        leave_one_radius_out(table)


def _old_predictions() -> dict[str, dict[str, list[float]]]:
    return json.loads((DATA / "old_model_predictions.json").read_text())


#: How closely a model's predictions on this CPU match those stored with the old files: the
#: MLP's forward pass goes through BLAS (tests/precision.py); interp is numpy's elementwise
#: arithmetic and np.interp, the same operations in the same order on any CPU: bit for bit.
STORED_PREDICTIONS_RTOL = {"mlp": ACROSS_CPUS, "interp": 0.0}

#: The same for a model fitted again here on the old files' table (an L-BFGS fit for the MLP).
REFIT_RTOL = {"mlp": REFIT_ACROSS_CPUS, "interp": 0.0}


@pytest.mark.parametrize("kind", ["mlp", "interp"])
def test_an_old_model_file_still_loads_and_predicts(kind: str):
    model = GainModel.load(DATA / f"old_model_{kind}.skops")
    assert model.metadata.features == ("r_o",) and model.metadata.feature_ranges is None
    assert model.metadata.ranges == {"r_o": (0.1, 0.4)}
    assert model.features_of(Scenario()) == {}
    rtol = STORED_PREDICTIONS_RTOL[kind]
    for r_o, (k1, k2) in _old_predictions()[kind].items():
        prediction = model.predict(float(r_o))
        np.testing.assert_allclose([prediction.k1, prediction.k2], [k1, k2], rtol=rtol, atol=0)
        assert prediction.features == {} and not prediction.extrapolated
    assert model.predict(0.5).out_of_range == ("r_o",)
    path = DATA / f"old_model_{kind}.skops"
    result = runner.invoke(app, ["predict", "--model", str(path), "--r-o", "0.25", "--json"])
    assert result.exit_code == 0, result.output
    shown = json.loads(result.stdout)["k1"]
    np.testing.assert_allclose(shown, _old_predictions()[kind]["0.25"][0], rtol=rtol, atol=0)
    assert shown == model.predict(0.25).k1  # the same computation on this machine: exact


def _old_table() -> pd.DataFrame:
    """The table the old files were fitted on (tests/data/old_model_*.skops)."""
    rows = [
        {
            "r_o": r_o,
            "k1": 10 + 100 * r_o + rank,
            "k2": 5 + 20 * r_o - rank,
            "score": 1 - 0.1 * rank,
            "rank": rank,
        }
        for r_o in (0.1, 0.2, 0.3, 0.4)
        for rank in (1, 2)
    ]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("kind", ["mlp", "interp"])
def test_a_single_feature_model_is_the_one_fitted_before_features(kind: str):
    """Refitting the old files' table gives their predictions: the paper's models unchanged
    (to REFIT_RTOL: the files were fitted on another CPU)."""
    old = GainModel.load(DATA / f"old_model_{kind}.skops")
    if old.metadata.versions.get("scikit-learn") != importlib.metadata.version("scikit-learn"):
        pytest.skip("the old files were fitted with another scikit-learn")
    new = fit_model(_old_table(), FitSettings(kind, seed=0), scenario=Scenario())
    assert new.metadata.dataset_sha256 == old.metadata.dataset_sha256
    radii = np.array([0.05, 0.15, 0.25, 0.35, 0.5])
    np.testing.assert_allclose(
        new.predict_raw(radii)[0], old.predict_raw(radii)[0], rtol=REFIT_RTOL[kind], atol=0
    )


def test_a_newer_format_version_is_refused(tmp_path: Path, models):
    import skops.io as sio

    path = models["interp"].save(tmp_path / "gains.skops")
    payload = sio.load(path, trusted=sio.get_untrusted_types(file=path))
    assert payload["format_version"] == MODEL_FORMAT_VERSION == 3
    payload["format_version"] = 4
    sio.dump(payload, path)
    with pytest.raises(ModelError, match="reads versions 2, 3"):
        GainModel.load(path)


def test_metadata_with_ranges_that_do_not_match_its_features_is_refused(models):
    values = models["mlp"].metadata.as_dict()
    values["feature_ranges"] = {"r_o": [0.1, 0.4]}
    with pytest.raises(ModelError, match="feature ranges name"):
        ModelMetadata.from_dict(values)
    values = models["mlp"].metadata.as_dict()
    values["features"] = ["obstacle_phase", "r_o", "t_move"]
    with pytest.raises(ModelError, match="first feature must be r_o"):
        ModelMetadata.from_dict(values)


# --- the command line ---------------------------------------------------------------------


def _one_error_line(result) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("cbfsweep: error:"), result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory, table: pd.DataFrame) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("features")
    dataset = folder / "family.csv"
    table.to_csv(dataset, index=False)
    model = folder / "gains.skops"
    result = runner.invoke(
        app,
        ["train", "--dataset", str(dataset), "--out", str(model), "--model", "interp", "--json"],
    )
    assert result.exit_code == 0, result.output
    off_grid = folder / "off_grid.toml"
    off_grid.write_text("[scenario]\nobstacle_phase = 0.42\nt_move = 8.5\n")
    beyond = folder / "beyond.toml"
    beyond.write_text("[scenario]\nobstacle_phase = 0.9\nt_move = 8.5\n")
    return {"dataset": dataset, "model": model, "off_grid": off_grid, "beyond": beyond}


def test_train_on_a_family_table_fits_every_feature(files: dict[str, Path]):
    result = runner.invoke(
        app,
        ["train", "--dataset", str(files["dataset"]), "--out", str(files["model"]), "--json"],
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["metadata"]["features"] == ["r_o", "obstacle_phase", "t_move"]
    assert payload["metadata"]["feature_ranges"]["t_move"] == [8.0, 12.0]
    assert payload["cv"] is None and payload["loso"] is None  # family: only --loso validates


def test_predict_takes_the_features_from_the_scenario_file(files: dict[str, Path]):
    args = ["predict", "--model", str(files["model"]), "--r-o", "0.25", "--json"]
    result = runner.invoke(app, [*args, "--scenario", str(files["off_grid"])])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["features"] == {"obstacle_phase": 0.42, "t_move": 8.5}
    model = GainModel.load(files["model"])
    expected = model.predict(0.25, {"obstacle_phase": 0.42, "t_move": 8.5})
    assert (payload["k1"], payload["k2"]) == (expected.k1, expected.k2)
    assert payload["extrapolated"] is False and payload["out_of_range"] == []


def test_predict_warns_about_a_feature_outside_its_trained_range(files: dict[str, Path]):
    result = runner.invoke(
        app,
        [
            "predict",
            "--model",
            str(files["model"]),
            "--r-o",
            "0.25",
            "--scenario",
            str(files["beyond"]),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "obstacle_phase = 0.9 is outside the trained range" in result.stderr
    payload = json.loads(result.stdout)
    assert payload["out_of_range"] == ["obstacle_phase"] and payload["extrapolated"] is True


def test_predict_without_the_model_s_features_is_one_error_line(files: dict[str, Path]):
    line = _one_error_line(
        runner.invoke(app, ["predict", "--model", str(files["model"]), "--r-o", "0.25"])
    )
    assert "obstacle_phase, t_move" in line and "--scenario" in line
    line = _one_error_line(
        runner.invoke(
            app, ["predict", "--model", str(files["model"]), "--r-o", "0.25", "--simulate"]
        )
    )
    assert "obstacle_phase, t_move" in line


def test_train_loso_needs_a_database_and_a_family_table(files: dict[str, Path], tmp_path: Path):
    out = tmp_path / "gains.skops"
    line = _one_error_line(
        runner.invoke(
            app, ["train", "--dataset", str(files["dataset"]), "--out", str(out), "--loso"]
        )
    )
    assert "--loso needs --db" in line
    single = tmp_path / "single.csv"
    pd.read_csv(files["dataset"])[["r_o", "k1", "k2", "score", "rank"]].to_csv(single, index=False)
    db = tmp_path / "empty.sqlite"
    from cbfsweep.results.store import Store

    Store.create_or_open(db).close()
    line = _one_error_line(
        runner.invoke(
            app,
            ["train", "--dataset", str(single), "--out", str(out), "--loso", "--db", str(db)],
        )
    )
    assert "needs a family table" in line
    assert not out.exists()


def test_train_refuses_a_family_column_no_scenario_gives(table, tmp_path: Path):
    dataset = tmp_path / "family.csv"
    table.assign(obstacle_speed=0.2).to_csv(dataset, index=False)  # not a scenario field
    out = tmp_path / "gains.skops"
    line = _one_error_line(
        runner.invoke(app, ["train", "--dataset", str(dataset), "--out", str(out)])
    )
    assert "obstacle_speed are not scenario features" in line and not out.exists()


def test_train_names_the_columns_of_a_single_scenario_table_it_does_not_learn(
    table, tmp_path: Path
):
    dataset = tmp_path / "single.csv"
    single = table[table["scenario_hash"] == table["scenario_hash"].iloc[0]]
    single.drop(columns="scenario_hash").to_csv(dataset, index=False)
    out = tmp_path / "gains.skops"
    result = runner.invoke(
        app, ["train", "--dataset", str(dataset), "--out", str(out), "--model", "interp"]
    )
    assert result.exit_code == 0, result.output
    said = " ".join(result.stderr.split())
    assert "obstacle_phase, t_move are not learned" in said
    assert GainModel.load(out).metadata.features == ("r_o",)


def test_a_vector_feature_frees_only_its_component(table):
    offsets = table.rename(columns={"t_move": "obstacle_offset_y"}).assign(
        obstacle_offset_y=lambda t: (t["obstacle_offset_y"] - 10.0) / 100.0
    )
    trained = Scenario(obstacle_offset=(0.0, -0.02, 0.0))
    model = fit_model(offsets, FitSettings("interp"), scenario=trained)
    assert model.features == ("r_o", "obstacle_phase", "obstacle_offset_y")
    given = Scenario(obstacle_phase=0.6, obstacle_offset=(0.0, 0.01, 0.0))
    assert model.scenario_for(given) == given
    assert model.features_of(given) == {"obstacle_phase": 0.6, "obstacle_offset_y": 0.01}
    with pytest.raises(ConfigError, match="obstacle_offset"):
        model.scenario_for(Scenario(obstacle_offset=(0.0, 0.01, 0.05)))  # z was not learned
    moving = fit_model(
        table.rename(columns={"t_move": "obstacle1_velocity_x"}),
        FitSettings("interp"),
        scenario=Scenario(
            obstacles=(
                ObstacleSpec(phase=0.5),
                ObstacleSpec(radius=0.1, centre=(0.6, 0.6, 0.4), velocity=(8.0, 0.0, 0.0)),
            )
        ),
    )
    faster = Scenario(
        obstacles=(
            ObstacleSpec(phase=0.4),
            ObstacleSpec(radius=0.1, centre=(0.6, 0.6, 0.4), velocity=(10.0, 0.0, 0.0)),
        )
    )
    assert moving.scenario_for(faster) == faster  # obstacle 0's phase and 1's v_x are learned
    bigger = Scenario(
        obstacles=(
            ObstacleSpec(phase=0.4),
            ObstacleSpec(radius=0.2, centre=(0.6, 0.6, 0.4), velocity=(10.0, 0.0, 0.0)),
        )
    )
    with pytest.raises(ConfigError, match="obstacles"):
        moving.scenario_for(bigger)


def test_validate_runs_a_family_model_at_an_off_grid_scenario(table, files, tmp_path: Path):
    from cbfsweep.pipeline.validate import validation_scenario
    from cbfsweep.results.store import Store

    model = fit_model(
        table, FitSettings("interp"), scenario=Scenario(obstacle_phase=0.3, t_move=8.0)
    )
    with Store.create_or_open(tmp_path / "empty.sqlite") as store:  # holds no run of it
        chosen = validation_scenario(store, model, None, files["off_grid"])
        assert chosen == Scenario(obstacle_phase=0.42, t_move=8.5)
        other = tmp_path / "other.toml"
        other.write_text("[scenario]\nobstacle_phase = 0.42\nkp = 90.0\n")
        with pytest.raises(ConfigError, match="kp"):
            validation_scenario(store, model, None, other)


def test_top_ranks_fits_the_best_rows_only(table, tmp_path: Path):
    # ranks 2 and 3 far from rank 1: a fit on every row is pulled towards them
    spread = table.assign(k1=table["k1"] + 30.0 * (table["rank"] - 1))
    best = spread[spread["rank"] == 1]
    X, target = _inputs(best), best[["k1", "k2"]].to_numpy(float)
    every = fit_model(spread, FitSettings("mlp", seed=1))
    top = fit_model(spread, FitSettings("mlp", seed=1, top_ranks=1))
    assert top.metadata.top_ranks == 1 and every.metadata.top_ranks is None
    error_every = np.abs(every.predict_raw(X)[0][:, 0] - target[:, 0]).mean()
    error_top = np.abs(top.predict_raw(X)[0][:, 0] - target[:, 0]).mean()
    assert error_every > 20.0 and error_top < 5.0  # the mean of ranks 1-3 is 30 away
    with pytest.raises(ConfigError, match="top ranks"):
        fit_model(spread, FitSettings("mlp", top_ranks=0))
    dataset = tmp_path / "spread.csv"
    spread.to_csv(dataset, index=False)
    out = tmp_path / "gains.skops"
    result = runner.invoke(
        app,
        ["train", "--dataset", str(dataset), "--out", str(out), "--top-ranks", "1", "--json"],
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["metadata"]["top_ranks"] == 1
    assert GainModel.load(out).metadata.top_ranks == 1
