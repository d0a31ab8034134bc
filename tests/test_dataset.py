"""The top-k training table: against a direct pandas computation, file round trips, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from model_db import FakeRun, build_db

from cbfsweep.core.config import Scenario
from cbfsweep.exceptions import ConfigError, StoreError
from cbfsweep.pipeline.dataset import (
    DATASET_COLUMNS,
    database_scenario_hash,
    dataset_sha256,
    grid_gain_range,
    read_dataset,
    top_k,
    write_dataset,
)
from cbfsweep.results.score import score_frame, write_scores
from cbfsweep.results.store import Store

GAINS = (1.0, 5.0, 10.0, 30.0, 100.0)


@pytest.fixture(scope="module")
def random_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 radii × 25 gain pairs with random statuses and metrics, and some exact ties."""
    rng = np.random.default_rng(7)
    runs = []
    for r_o in (0.1, 0.2, 0.4):
        for k1 in GAINS:
            for k2 in GAINS:
                status = rng.choice(["good", "good", "collided", "stalled", "failed"])
                effort = float(rng.choice([1800.0, 1850.0, 1900.0]))  # ties on purpose
                tsep = float(rng.choice([0.5, 0.7]))
                runs.append(FakeRun(r_o, k1, k2, str(status), effort, effort / 30, tsep))
    path = build_db(tmp_path_factory.mktemp("db") / "random.sqlite", runs)
    with Store.open(path) as store:
        write_scores(store)
    return path


def _pandas_top_k(runs: pd.DataFrame, k: int) -> pd.DataFrame:
    runs = runs.assign(good_run=runs["status"] == "good")
    runs["score"] = score_frame(runs)
    good = runs[runs["good_run"] & (runs["score"] > 0)]
    ordered = good.sort_values(
        ["r_o", "score", "k1", "k2", "run_id"], ascending=[True, False, True, True, True]
    )
    top = ordered.groupby("r_o").head(k).copy()
    top["rank"] = top.groupby("r_o").cumcount() + 1
    return top.loc[:, list(DATASET_COLUMNS)].reset_index(drop=True)


@pytest.mark.parametrize("k", [1, 3, 5, 30])
def test_top_k_matches_pandas(random_db: Path, k: int):
    with Store.open(random_db) as store:
        table = top_k(store, k)
        expected = _pandas_top_k(store.runs_frame(), k)
    pd.testing.assert_frame_equal(table, expected, check_dtype=False)
    assert list(table.columns) == list(DATASET_COLUMNS)
    assert (table.groupby("r_o")["rank"].max() <= k).all()
    assert (table["score"] > 0).all()


def test_scores_are_non_increasing_with_rank(random_db: Path):
    with Store.open(random_db) as store:
        table = top_k(store, 10)
    for _, part in table.groupby("r_o"):
        assert part["rank"].tolist() == list(range(1, len(part) + 1))
        assert np.all(np.diff(part["score"].to_numpy()) <= 0)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_file_round_trip_keeps_the_table_and_its_hash(random_db: Path, tmp_path: Path, suffix):
    with Store.open(random_db) as store:
        table = top_k(store, 5)
    path = write_dataset(table, tmp_path / f"sub/top5{suffix}")
    back = read_dataset(path)
    pd.testing.assert_frame_equal(back, table, check_dtype=False)
    assert dataset_sha256(back) == dataset_sha256(table)
    assert not list(path.parent.glob(".*tmp"))


def test_the_hash_sees_a_changed_gain(random_db: Path):
    with Store.open(random_db) as store:
        table = top_k(store, 5)
    changed = table.copy()
    changed.loc[0, "k1"] += 1e-9
    assert dataset_sha256(changed) != dataset_sha256(table)


def test_gain_range_and_scenario_of_the_database(random_db: Path):
    with Store.open(random_db) as store:
        assert grid_gain_range(store) == (1.0, 100.0)
        assert database_scenario_hash(store) == store.query("scenario_hashes")["scenario_hash"][0]
        with pytest.raises(ConfigError, match="no runs of scenario"):
            database_scenario_hash(store, "nope")


def test_an_unscored_database_is_refused(tmp_path: Path):
    path = build_db(tmp_path / "unscored.sqlite", [FakeRun(0.1, 10, 10)])
    with Store.open(path) as store, pytest.raises(StoreError, match="run `cbfsweep score"):
        top_k(store, 5)


def test_no_good_run_is_an_error(tmp_path: Path):
    path = build_db(tmp_path / "bad.sqlite", [FakeRun(0.1, 1, 1, "collided")])
    with Store.open(path) as store:
        write_scores(store)
        with pytest.raises(StoreError, match="no good scored run"):
            top_k(store, 5)


def test_several_scenarios_need_a_choice(tmp_path: Path):
    path = tmp_path / "two.sqlite"
    build_db(path, [FakeRun(0.1, 10, 10)])
    other = Scenario(kp=90.0)
    build_db(path, [FakeRun(0.1, 10, 10)], scenario=other)
    with Store.open(path) as store:
        write_scores(store)
        with pytest.raises(ConfigError, match="choose one with scenario_hash or scenario_file"):
            top_k(store, 5)
        hashes = store.query("scenario_hashes")["scenario_hash"].tolist()
        assert len(top_k(store, 5, scenario_hash=hashes[0])) == 1


@pytest.mark.parametrize("k", [0, -1])
def test_top_k_must_be_positive(random_db: Path, k: int):
    with Store.open(random_db) as store, pytest.raises(ConfigError, match="positive integer"):
        top_k(store, k)


GOOD_ROW = {"r_o": 0.1, "k1": 10.0, "k2": 10.0, "score": 1.0, "rank": 1}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"r_o": 0.0}, "r_o .* must be positive"),
        ({"r_o": -0.2}, "r_o .* must be positive"),
        ({"k2": -1.0}, "k2 must be positive"),
        ({"k1": float("nan")}, "non-finite"),
        ({"score": "x"}, "non-finite"),
        ({"rank": 0}, "rank must hold integers"),
    ],
)
def test_bad_values_are_refused(tmp_path: Path, change: dict, message: str):
    path = tmp_path / "bad.csv"
    pd.DataFrame([GOOD_ROW | change]).to_csv(path, index=False)
    with pytest.raises(ConfigError, match=message):
        read_dataset(path)


def test_bad_files_are_refused(tmp_path: Path):
    with pytest.raises(ConfigError, match="no such file"):
        read_dataset(tmp_path / "missing.csv")
    with pytest.raises(ConfigError, match=r"\.csv or \.parquet"):
        read_dataset(tmp_path / "table.xlsx")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ConfigError, match="empty"):
        read_dataset(empty)
    header_only = tmp_path / "header.csv"
    header_only.write_text("r_o,k1,k2,score,rank\n")
    with pytest.raises(ConfigError, match="no rows"):
        read_dataset(header_only)
    missing = tmp_path / "missing_cols.csv"
    pd.DataFrame([{"r_o": 0.1, "k1": 1.0}]).to_csv(missing, index=False)
    with pytest.raises(ConfigError, match=r"missing column.*k2, score, rank"):
        read_dataset(missing)
    corrupt = tmp_path / "corrupt.parquet"
    corrupt.write_bytes(b"not parquet at all")
    with pytest.raises(ConfigError, match="cannot read"):
        read_dataset(corrupt)
    with pytest.raises(ConfigError, match=r"\.csv or \.parquet"):
        write_dataset(pd.DataFrame([GOOD_ROW]), tmp_path / "table.json")
