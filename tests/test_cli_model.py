"""score → dataset → train → predict → validate through the CLI, on a real smoke sweep."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.simulate import Metrics
from cbfsweep.pipeline.surrogate import GainModel
from cbfsweep.results.score import ranked_runs
from cbfsweep.results.store import Store

runner = CliRunner()

METRIC_NAMES = tuple(Metrics.__dataclass_fields__)


@pytest.fixture(scope="module")
def smoke_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke grid (2 radii × 3 × 3 gains: collisions, stalls and good runs), swept once."""
    path = tmp_path_factory.mktemp("smoke") / "smoke.sqlite"
    result = runner.invoke(app, ["run", "--grid", "smoke", "--db", str(path), "--jobs", "2"])
    assert result.exit_code == 0, result.output
    return path


@pytest.fixture(scope="module")
def scored_db(smoke_db: Path) -> Path:
    result = runner.invoke(app, ["score", "--db", str(smoke_db)])
    assert result.exit_code == 0, result.output
    return smoke_db


@pytest.fixture(scope="module")
def cv_table(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A four-radius training table (the smoke sweep has only two radii, too few for CV)."""
    rows = [
        {"r_o": r, "k1": 10 + 40 * r + i, "k2": 8 + 30 * r - i, "score": 1 - 0.1 * i, "rank": i + 1}
        for r in (0.1, 0.2, 0.3, 0.4)
        for i in range(3)
    ]
    path = tmp_path_factory.mktemp("cv") / "table.parquet"
    pd.DataFrame(rows).to_parquet(path)
    return path


@pytest.fixture(scope="module")
def model_file(scored_db: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("model")
    table = folder / "top3.csv"
    result = runner.invoke(
        app, ["dataset", "--db", str(scored_db), "--top-k", "3", "--out", str(table)]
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
            str(scored_db),
        ],
    )
    assert result.exit_code == 0, result.output
    return model


def _error(result) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("cbfsweep: error:"), result.stderr
    return lines[0]


def test_score_counts_every_outcome_per_radius(smoke_db: Path):
    result = runner.invoke(app, ["score", "--db", str(smoke_db), "--json", "--compare"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["runs"] == 18 and payload["effort"] == "ctrl_effort"
    for radius in payload["radii"]:
        outcomes = sum(radius[s] for s in ("good", "collided", "stalled", "diverged", "failed"))
        assert outcomes == radius["runs"] == 9
        assert radius["good"] >= 1 and radius["collided"] >= 1 and radius["stalled"] >= 1
        assert radius["score"] > 0 and radius["k1"] > 0
    assert {a["r_o"] for a in payload["agreement"]} == {0.1, 0.3}
    with Store.open(smoke_db) as store:
        scores = store.query("SELECT COUNT(*) AS n, MAX(score) AS best FROM scores")
        runs = store.runs_frame()
        good = store.query("SELECT COUNT(*) AS n FROM scores WHERE score > 0")["n"][0]
    assert scores["n"][0] == 18 and scores["best"][0] <= 1.0
    assert good == int(runs["good_run"].sum())


def test_score_human_output_names_the_best_run(scored_db: Path):
    result = runner.invoke(app, ["score", "--db", str(scored_db), "--effort", "ctrl_effort"])
    assert result.exit_code == 0, result.output
    assert "collided" in result.stdout and "stalled" in result.stdout and "best" in result.stdout


def test_dataset_is_the_ranked_good_runs(scored_db: Path, tmp_path: Path):
    out = tmp_path / "top2.parquet"
    result = runner.invoke(
        app, ["dataset", "--db", str(scored_db), "--top-k", "2", "--out", str(out), "--json"]
    )
    assert result.exit_code == 0, result.output
    table = pd.read_parquet(out)
    assert list(table.columns) == ["r_o", "k1", "k2", "score", "rank"]
    with Store.open(scored_db) as store:
        ranked = ranked_runs(store, rank_max=2)
        good = store.runs_frame(status="good")
    assert table[["r_o", "k1", "k2", "rank"]].values.tolist() == (
        ranked[["r_o", "k1", "k2", "rank"]].values.tolist()
    )
    pairs = set(zip(good["r_o"], good["k1"], good["k2"], strict=True))
    assert all((r.r_o, r.k1, r.k2) in pairs for r in table.itertuples())


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
def test_train_reports_leave_one_radius_out(cv_table: Path, tmp_path: Path):
    for kind in ("mlp", "gp", "interp"):
        out = tmp_path / f"{kind}.skops"
        result = runner.invoke(
            app,
            [
                "train",
                "--dataset",
                str(cv_table),
                "--out",
                str(out),
                "--model",
                kind,
                "--seed",
                "1",
                "--json",
            ],
        )
        assert result.exit_code == 0, result.output
        payload = json.loads(result.stdout)
        assert len(payload["cv_folds"]) == 4 and payload["cv"]["mae_k1"] >= 0
        assert payload["metadata"]["kind"] == kind and out.is_file()
        assert ("coverage" in payload["cv"]) == (kind == "gp")
        stored = GainModel.load(out).metadata  # the report compares the kinds from the files
        assert stored.cv == payload["cv"] == payload["metadata"]["cv"]
        assert stored.cv_folds is not None and len(stored.cv_folds) == 4
        assert [f["r_o"] for f in stored.cv_folds] == [f["r_o"] for f in payload["cv_folds"]]
        assert stored.cv_folds[0]["log_err"] == pytest.approx(payload["cv_folds"][0]["log_err"])
        assert stored.cv_simulated is None
    human = runner.invoke(
        app, ["train", "--dataset", str(cv_table), "--out", str(tmp_path / "h.skops")]
    )
    assert human.exit_code == 0 and "leave-one-radius-out" in human.stdout


def test_predict_simulate_json_has_the_gains_and_every_metric(model_file: Path):
    result = runner.invoke(
        app, ["predict", "--model", str(model_file), "--r-o", "0.2", "--simulate", "--json"]
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["r_o"] == 0.2 and payload["k1"] > 0 and payload["k2"] > 0
    for name in METRIC_NAMES:
        assert name in payload
    assert isinstance(payload["good_run"], bool) and payload["extrapolated"] is False


def test_predict_warns_outside_the_trained_range(model_file: Path):
    result = runner.invoke(app, ["predict", "--model", str(model_file), "--r-o", "0.5"])
    assert result.exit_code == 0, result.output
    assert "κ1 =" in result.stdout and "extrapolation" in result.stdout
    assert "outside the trained range" in result.stderr


def test_validate_judges_a_held_out_radius(model_file: Path, scored_db: Path):
    result = runner.invoke(
        app,
        [
            "validate",
            "--model",
            str(model_file),
            "--db",
            str(scored_db),
            "--radii",
            "0.2",
            "--jobs",
            "2",
            "--json",
        ],
    )
    assert result.exit_code in (0, 1), result.output
    payload = json.loads(result.stdout)
    (radius,) = payload["radii"]
    assert radius["held_out"] and radius["local_runs"] == 9
    assert payload["all_good"] == radius["good_run"] == (result.exit_code == 0)
    if radius["good_run"]:
        assert 0 < radius["relative_score"] <= 1
    else:
        assert radius["relative_score"] == 0 or radius["relative_score"] is None


def test_bad_input_is_one_line_and_exit_2(model_file: Path, scored_db: Path, tmp_path: Path):
    missing = tmp_path / "nope.skops"
    assert "no such model file" in _error(
        runner.invoke(app, ["predict", "--model", str(missing), "--r-o", "0.2"])
    )
    corrupt = tmp_path / "corrupt.skops"
    corrupt.write_bytes(b"garbage")
    assert "not a readable cbfsweep gain model" in _error(
        runner.invoke(app, ["predict", "--model", str(corrupt), "--r-o", "0.2"])
    )
    for r_o in ("0", "-0.1"):
        assert "r_o" in _error(
            runner.invoke(app, ["predict", "--model", str(model_file), "--r-o", r_o])
        )
    empty = tmp_path / "empty.csv"
    empty.write_text("r_o,k1,k2,score,rank\n")
    assert "no rows" in _error(
        runner.invoke(app, ["train", "--dataset", str(empty), "--out", str(tmp_path / "m.skops")])
    )
    columns = tmp_path / "columns.csv"
    columns.write_text("r_o,k1\n0.1,10\n")
    assert "missing column" in _error(
        runner.invoke(app, ["train", "--dataset", str(columns), "--out", str(tmp_path / "m.skops")])
    )
    assert "model must be one of" in _error(
        runner.invoke(
            app,
            [
                "train",
                "--dataset",
                str(columns),
                "--out",
                str(tmp_path / "m.skops"),
                "--model",
                "x",
            ],
        )
    )
    assert "effort must be one of" in _error(
        runner.invoke(app, ["score", "--db", str(scored_db), "--effort", "torque"])
    )
    assert "radius" in _error(
        runner.invoke(
            app, ["validate", "--model", str(model_file), "--db", str(scored_db), "--radii", "a"]
        )
    )
    assert _error(runner.invoke(app, ["score", "--db", str(tmp_path / "none.sqlite")]))
    assert not (tmp_path / "m.skops").exists()


def test_dataset_of_an_unscored_database_is_refused(tmp_path: Path):
    db = tmp_path / "fresh.sqlite"
    Store.create_or_open(db).close()
    assert "cbfsweep score" in _error(
        runner.invoke(app, ["dataset", "--db", str(db), "--out", str(tmp_path / "t.csv")])
    )


def test_console_script_exit_code(tmp_path: Path):
    """The installed entry point maps a missing model to exit code 2 too."""
    proc = subprocess.run(
        [
            str(Path(sys.executable).parent / "cbfsweep"),
            "predict",
            "--model",
            str(tmp_path / "x"),
            "--r-o",
            "0.2",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2 and "cbfsweep: error:" in proc.stderr


def test_validate_says_plainly_when_a_radius_is_not_good(scored_db: Path, tmp_path: Path):
    table = tmp_path / "weak.csv"
    pd.DataFrame(
        {"r_o": [0.1, 0.3], "k1": [1.0, 1.0], "k2": [1.0, 1.0], "score": 1.0, "rank": 1}
    ).to_csv(table, index=False)
    model = tmp_path / "weak.skops"
    trained = runner.invoke(
        app, ["train", "--dataset", str(table), "--out", str(model), "--model", "interp"]
    )
    assert trained.exit_code == 0, trained.output
    result = runner.invoke(
        app,
        [
            "validate",
            "--model",
            str(model),
            "--db",
            str(scored_db),
            "--radii",
            "0.2",
            "--factor",
            "1.2",
            "--jobs",
            "2",
        ],
    )
    assert result.exit_code == 1, result.output
    assert "NOT every radius is a good run: 0.2 m (collided)" in result.stdout
