"""Which score ranked a training table (``score_kind``), and the model trained on it."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from test_bad_input import assert_one_error_line, run_main
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.pipeline.dataset import dataset_sha256, read_dataset, write_dataset
from cbfsweep.pipeline.surrogate import GainModel
from cbfsweep.pipeline.table_score import SCORE_COLUMN, table_score, with_score

runner = CliRunner()
DATA = Path(__file__).parent / "data"

#: A paper-format table of three radii (interp trains on it in milliseconds).
TABLE = pd.DataFrame(
    {
        "r_o": [0.1, 0.2, 0.3],
        "k1": [10.0, 20.0, 40.0],
        "k2": [5.0, 10.0, 15.0],
        "score": [0.9, 0.95, 0.8],
        "rank": [1, 1, 1],
    }
)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_robust_table_trains_a_model_that_says_robust(tmp_path: Path, suffix: str):
    table = tmp_path / f"robust{suffix}"
    write_dataset(with_score(TABLE, "robust"), table)
    raw = pd.read_csv(table) if suffix == ".csv" else pd.read_parquet(table)
    assert list(raw.columns) == [*TABLE.columns, SCORE_COLUMN] and table_score(raw) == "robust"
    # the column is no part of the canonical table: the same hash as the paper's table
    assert dataset_sha256(read_dataset(table)) == dataset_sha256(TABLE)
    model = tmp_path / "m.skops"
    args = ["train", "--dataset", str(table), "--out", str(model), "--model", "interp"]
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["score"] == "robust" == payload["metadata"]["score"]
    assert GainModel.load(model).metadata.score == "robust"
    shown = runner.invoke(app, args)
    assert "ranked by the robust score" in shown.stdout
    predicted = runner.invoke(app, ["predict", "--model", str(model), "--r-o", "0.2", "--json"])
    assert json.loads(predicted.stdout)["model_score"] == "robust"


def test_a_table_without_the_column_is_paper(tmp_path: Path):
    table = tmp_path / "paper.csv"
    write_dataset(TABLE, table)
    assert list(pd.read_csv(table).columns) == list(TABLE.columns)  # the columns as they were
    model = tmp_path / "m.skops"
    args = ["train", "--dataset", str(table), "--out", str(model), "--model", "interp", "--json"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["score"] == "paper"
    assert GainModel.load(model).metadata.score == "paper"


@pytest.mark.parametrize("name", ["old_model_interp.skops", "old_model_mlp.skops"])
def test_an_old_model_file_loads_as_paper(name: str):
    assert GainModel.load(DATA / name).metadata.score == "paper"


@pytest.mark.parametrize("values", [["robust", "paper", "robust"], ["bogus"] * 3])
def test_a_table_whose_score_column_is_not_one_known_score_is_refused(
    tmp_path: Path, values: list[str]
):
    table = tmp_path / "bad.csv"
    TABLE.assign(**{SCORE_COLUMN: values}).to_csv(table, index=False)
    code, _, err = run_main(
        ["train", "--dataset", str(table), "--out", str(tmp_path / "m.skops"), "--model", "interp"]
    )
    assert_one_error_line(code, err, SCORE_COLUMN)
    assert not (tmp_path / "m.skops").exists()
