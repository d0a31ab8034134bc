"""A model records the scenario it was trained on; predict and validate run it there only."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from model_db import FakeRun, build_db
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario, run_id, scenario_hash
from cbfsweep.exceptions import ConfigError, ModelError
from cbfsweep.pipeline import validate
from cbfsweep.pipeline.surrogate import FitSettings, GainModel, ModelMetadata, fit_model
from cbfsweep.results.score import write_scores
from cbfsweep.results.store import Store

runner = CliRunner()

#: Another obstacle placement and controller: a model trained on it is not valid elsewhere.
OTHER = Scenario(kp=90.0, obstacle_offset=(0.0, 0.05, 0.0))


def _one_error_line(result) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("cbfsweep: error:"), result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A scored database of two scenarios, the training table of OTHER, and TOML files."""
    folder = tmp_path_factory.mktemp("scenario")
    db = folder / "two.sqlite"
    radii = (0.1, 0.2, 0.3)
    build_db(db, [FakeRun(r, k1, 5.0) for r in radii for k1 in (5.0, 10.0)])
    build_db(db, [FakeRun(r, k1, 8.0) for r in radii for k1 in (10.0, 20.0)], scenario=OTHER)
    with Store.open(db) as store:
        write_scores(store)
    other = folder / "other.toml"
    other.write_text("[scenario]\nkp = 90.0\nobstacle_offset = [0.0, 0.05, 0.0]\n")
    default = folder / "default.toml"
    default.write_text("[scenario]\nkp = 100.0\n")
    table = folder / "top2.csv"
    result = runner.invoke(
        app, ["dataset", "--db", str(db), "--out", str(table), "--scenario", str(other)]
    )
    assert result.exit_code == 0, result.output
    model = folder / "gains.skops"
    result = runner.invoke(
        app,
        [
            "train",
            "--dataset",
            str(table),
            "--out",
            str(model),
            "--model",
            "interp",
            "--db",
            str(db),
            "--scenario-hash",
            scenario_hash(OTHER),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    return {"db": db, "other": other, "default": default, "table": table, "model": model}


def test_train_records_the_scenario_it_was_told(files: dict[str, Path], tmp_path: Path):
    meta = GainModel.load(files["model"]).metadata
    assert meta.scenario_hash == scenario_hash(OTHER) and meta.scenario == OTHER.as_dict()
    assert meta.trained_scenario == OTHER
    by_file = tmp_path / "by_file.skops"
    result = runner.invoke(
        app,
        [
            "train",
            "--dataset",
            str(files["table"]),
            "--out",
            str(by_file),
            "--model",
            "interp",
            "--db",
            str(files["db"]),
            "--scenario",
            str(files["other"]),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["metadata"]["scenario"] == OTHER.as_dict()
    without_db = tmp_path / "without_db.skops"
    result = runner.invoke(
        app,
        [
            "train",
            "--dataset",
            str(files["table"]),
            "--out",
            str(without_db),
            "--model",
            "interp",
            "--scenario",
            str(files["other"]),
        ],
    )
    assert result.exit_code == 0, result.output
    assert GainModel.load(without_db).metadata.scenario_hash == scenario_hash(OTHER)


def test_train_on_several_scenarios_asks_for_the_option_it_has(
    files: dict[str, Path], tmp_path: Path
):
    out = tmp_path / "m.skops"
    args = ["train", "--dataset", str(files["table"]), "--out", str(out), "--model", "interp"]
    line = _one_error_line(runner.invoke(app, [*args, "--db", str(files["db"])]))
    assert "choose one with --scenario-hash" in line and scenario_hash(OTHER) in line
    line = _one_error_line(runner.invoke(app, [*args, "--scenario-hash", scenario_hash(OTHER)]))
    assert "--scenario-hash needs --db" in line
    line = _one_error_line(
        runner.invoke(
            app,
            [
                *args,
                "--db",
                str(files["db"]),
                "--scenario-hash",
                scenario_hash(Scenario()),
                "--scenario",
                str(files["other"]),
            ],
        )
    )
    assert "name different scenarios" in line
    assert not out.exists()


def test_predict_simulates_in_the_model_s_scenario(files: dict[str, Path]):
    result = runner.invoke(
        app,
        ["predict", "--model", str(files["model"]), "--r-o", "0.2", "--simulate", "--json"],
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["scenario_hash"] == scenario_hash(OTHER)
    spec = RunSpec(payload["r_o"], payload["k1"], payload["k2"])
    assert payload["run_id"] == run_id(OTHER, spec, payload["solver"])


def test_a_scenario_that_differs_from_the_model_s_is_refused(files: dict[str, Path]):
    line = _one_error_line(
        runner.invoke(
            app,
            [
                "predict",
                "--model",
                str(files["model"]),
                "--r-o",
                "0.2",
                "--simulate",
                "--scenario",
                str(files["default"]),
            ],
        )
    )
    assert "differs from the scenario the model was trained on" in line
    assert "obstacle_offset" in line and "kp" in line and "r_pad" not in line
    same = runner.invoke(
        app,
        [
            "predict",
            "--model",
            str(files["model"]),
            "--r-o",
            "0.2",
            "--scenario",
            str(files["other"]),
        ],
    )
    assert same.exit_code == 0, same.output
    line = _one_error_line(
        runner.invoke(
            app,
            [
                "validate",
                "--model",
                str(files["model"]),
                "--db",
                str(files["db"]),
                "--scenario-hash",
                scenario_hash(Scenario()),
            ],
        )
    )
    assert "kp" in line and "obstacle_offset" in line


def test_validate_runs_in_the_model_s_scenario(files: dict[str, Path], monkeypatch):
    seen: list[Scenario] = []

    def fake_validate(model: Any, radii: Any, scenario: Scenario, **kwargs: Any) -> list[Any]:
        seen.append(scenario)
        return []

    monkeypatch.setattr(validate, "validate_model", fake_validate)
    result = runner.invoke(
        app,
        ["validate", "--model", str(files["model"]), "--db", str(files["db"]), "--json"],
    )
    assert result.exit_code == 0, result.output
    assert seen == [OTHER] and json.loads(result.stdout)["scenario_hash"] == scenario_hash(OTHER)


def test_a_model_without_a_scenario_assumes_the_default_and_says_so(caplog):
    table = _table_of_two_radii()
    model = fit_model(table, FitSettings("interp"))
    assert model.metadata.scenario is None
    with caplog.at_level(logging.WARNING, logger="cbfsweep"):
        assert model.scenario_for(None) == Scenario()
    assert "records no scenario" in caplog.text
    assert model.scenario_for(OTHER) == OTHER
    trained = fit_model(table, FitSettings("interp"), scenario=OTHER)
    assert trained.scenario_for(None) == OTHER
    with pytest.raises(ConfigError, match=r"kp \(100\.0, trained with 90\.0\)"):
        trained.scenario_for(Scenario(obstacle_offset=(0.0, 0.05, 0.0)))


def _table_of_two_radii() -> pd.DataFrame:
    return pd.DataFrame(
        {"r_o": [0.1, 0.3], "k1": [10.0, 20.0], "k2": [5.0, 8.0], "score": 1.0, "rank": 1}
    )


def test_a_scenario_that_does_not_match_its_recorded_hash_is_refused(tmp_path: Path):
    model = fit_model(_table_of_two_radii(), FitSettings("interp"), scenario=OTHER)
    values = model.metadata.as_dict()
    with pytest.raises(ModelError, match="not the 'd4016b9cc8fc1c9f' it records"):
        ModelMetadata.from_dict({**values, "scenario_hash": scenario_hash(Scenario())})
    with pytest.raises(ModelError, match="unknown scenario key"):
        ModelMetadata.from_dict({**values, "scenario": {**OTHER.as_dict(), "mass": 3.0}})
