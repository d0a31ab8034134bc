"""A scenario family end to end: 2 obstacle phases × 1 r_o × a 3×3 gain grid, short runs.

Swept through the real engine into a real SQLite file: features stored and exported as named
columns, an interrupted family resumed without a duplicate, scores normalised within each
scenario point, and the training table per point (the single-scenario table unchanged).
"""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import Scenario, load_scenario
from cbfsweep.exceptions import ConfigError, StoreError
from cbfsweep.pipeline.dataset import (
    DATASET_COLUMNS,
    FAMILY_FIXED_COLUMNS,
    family_table,
    feature_columns,
    read_dataset,
    top_k,
    validate_dataset,
    write_dataset,
)
from cbfsweep.pipeline.family import plan_family, sweep_family
from cbfsweep.pipeline.grids import feature_names, load_grid
from cbfsweep.pipeline.sweep import Execution, Storing, SweepProgress
from cbfsweep.results.records import RUN_COLUMNS
from cbfsweep.results.score import normalised_scores, write_scores
from cbfsweep.results.store import Store, expected_schema_version

runner = CliRunner()

# Short runs (2500 steps of 2 ms) so that the 18 runs take seconds. Measured: 8 good, 5
# collided, 5 stalled, none diverged; (10, 10) and (30, 10) are good at both phases.
FAMILY_TOML = """
[grid]
name = "tiny-family"
r_o = [0.2]
k1 = [1, 10, 30]
k2 = [1, 10, 100]

[grid.scenario]
obstacle_phase = [0.4, 0.6]

[scenario]
t_move = 4.0
t_end = 5.0
dt = 0.002
log_dt = 0.02
"""


@pytest.fixture(scope="module")
def family_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("family") / "tiny.toml"
    path.write_text(FAMILY_TOML, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def family_db(family_file: Path) -> Path:
    """The family swept once through the command line (shared: copy before changing it)."""
    db = family_file.with_name("family.sqlite")
    result = runner.invoke(app, ["run", "--grid", str(family_file), "--db", str(db), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout.strip().splitlines()[-1])
    assert payload["total"] == 18 and payload["simulated"] == 18 and payload["points"] == 2
    assert len(set(payload["scenario_hashes"])) == 2
    assert payload["failed"] == payload["diverged"] == 0 and payload["good"] >= 6
    with Store.open(db) as store:
        write_scores(store)
    return db


def _runs(db: Path) -> pd.DataFrame:
    with Store.open(db, read_only=True) as store:
        return store.runs_frame()


def test_each_run_has_its_points_features_as_a_named_column(family_db: Path):
    runs = _runs(family_db)
    assert list(runs.columns) == [*RUN_COLUMNS, "obstacle_phase"]  # existing columns first
    assert len(runs) == 18 and runs["run_id"].is_unique
    with Store.open(family_db, read_only=True) as store:
        for key, part in runs.groupby("scenario_hash"):
            scenario = store.scenario(str(key))
            assert (part["obstacle_phase"] == scenario.obstacle_phase).all()
            assert len(part) == 9
    assert sorted(runs["obstacle_phase"].unique()) == [0.4, 0.6]
    # the physics differs between the points: the obstacle is elsewhere on the path
    by_point = runs.set_index(["obstacle_phase", "k1", "k2"])["min_clearance"]
    assert not np.allclose(by_point.loc[0.4].to_numpy(), by_point.loc[0.6].to_numpy())


def test_runs_json_and_export_show_the_feature_column(family_db: Path, tmp_path: Path):
    result = runner.invoke(app, ["runs", "--db", str(family_db), "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)["runs"]
    assert {row["obstacle_phase"] for row in rows} == {0.4, 0.6}
    out = tmp_path / "runs.csv"
    result = runner.invoke(app, ["export", "--db", str(family_db), "--out", str(out)])
    assert result.exit_code == 0, result.output
    exported = pd.read_csv(out)
    assert list(exported.columns) == [*RUN_COLUMNS, "obstacle_phase"]
    table = runner.invoke(app, ["runs", "--db", str(family_db)])
    assert "obstacle_phase" in table.stdout.replace("\n", "") or "obsta" in table.stdout


def test_the_sweeps_record_the_family_grid_one_row_per_point(family_db: Path):
    with Store.open(family_db, read_only=True) as store:
        sweeps = store.sweeps_frame()
    assert len(sweeps) == 2 and set(sweeps["grid_name"]) == {"tiny-family"}
    grids = {
        json.loads(text)["scenario_axes"][0]["values"] == [0.4, 0.6]
        for text in _sweep_column(family_db, "grid_json")
    }
    assert grids == {True}


def _sweep_column(db: Path, column: str) -> list[Any]:
    with sqlite3.connect(db) as connection:
        values = [row[0] for row in connection.execute(f"SELECT {column} FROM sweeps")]
    connection.close()
    return values


def test_rerun_of_a_finished_family_does_nothing(family_db: Path, tmp_path: Path):
    db = tmp_path / "copy.sqlite"
    shutil.copy(family_db, db)
    shutil.copytree(f"{family_db}-trajectories", f"{db}-trajectories")
    family_file = family_db.with_name("tiny.toml")
    before = db.read_bytes(), sorted(p.name for p in Path(f"{db}-trajectories").iterdir())
    result = runner.invoke(app, ["run", "--grid", str(family_file), "--db", str(db), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout.strip().splitlines()[-1])
    assert payload["nothing_to_do"] and payload["simulated"] == 0 and payload["reused"] == 18
    text = runner.invoke(app, ["run", "--grid", str(family_file), "--db", str(db)])
    assert "nothing to do: all 18 runs of grid tiny-family (2 scenario points)" in " ".join(
        text.stdout.split()
    )
    after = db.read_bytes(), sorted(p.name for p in Path(f"{db}-trajectories").iterdir())
    assert after == before  # not written
    assert len(_runs(db)) == 18


def test_an_interrupted_family_resumes_without_a_duplicate(
    family_file: Path, family_db: Path, tmp_path: Path
):
    grid, base = load_grid(str(family_file)), load_scenario(family_file)
    family = plan_family(grid, base, execution=Execution(jobs=1))
    db = tmp_path / "interrupted.sqlite"
    seen: list[SweepProgress] = []

    def stop_in_the_second_point(state: SweepProgress) -> None:
        seen.append(state)
        if state.simulated == 11:  # 9 runs of point 1, 2 of point 2
            raise KeyboardInterrupt

    with Store.create_or_open(db) as store, pytest.raises(KeyboardInterrupt):
        sweep_family(
            store, family, progress=stop_in_the_second_point, storing=Storing(commit_every=0.0)
        )
    assert all(s.total == 18 and s.to_run == 18 for s in seen)  # one display for the family
    stored = _runs(db)
    assert 10 <= len(stored) <= 11  # the run in hand when interrupted may be lost, no more
    with Store.open(db) as store:
        done = sweep_family(store, family)
    assert done.summary.reused == len(stored) and done.summary.simulated == 18 - len(stored)
    runs = _runs(db)
    assert len(runs) == 18 and runs["run_id"].is_unique
    assert sorted(_sweep_column(db, "id")) == [1, 2]  # the interrupted point's sweep resumed
    assert all(v is not None for v in _sweep_column(db, "finished_at"))
    reference = _runs(family_db)  # the same family swept in one go, through the command line
    assert sorted(runs["run_id"]) == sorted(reference["run_id"])


def test_scores_are_normalised_within_each_scenario_point(family_db: Path):
    with Store.open(family_db, read_only=True) as store:
        runs = store.runs_frame().merge(
            store.query("SELECT run_id, score FROM scores"), on="run_id"
        )
    for _, part in runs.groupby("obstacle_phase"):
        good = (part["status"] == "good").to_numpy() & part["good_run"].to_numpy()
        alone = normalised_scores(
            part["ctrl_effort"].to_numpy(float), part["track_sep"].to_numpy(float), good
        )
        np.testing.assert_allclose(part["score"].to_numpy(), alone, rtol=0, atol=1e-12)
        assert good.any() and part["score"].max() <= 1.0


def test_dataset_of_a_family_is_the_top_k_of_each_point(family_db: Path, tmp_path: Path):
    with Store.open(family_db, read_only=True) as store:
        table = top_k(store, k=2)
    assert list(table.columns) == [
        "r_o",
        "obstacle_phase",
        "scenario_hash",
        "k1",
        "k2",
        "score",
        "rank",
    ]
    assert feature_columns(table) == ("obstacle_phase",)
    assert set(FAMILY_FIXED_COLUMNS) == {"r_o", "k1", "k2", "score", "rank", "scenario_hash"}
    assert len(table) == 4
    runs = _runs(family_db)
    with Store.open(family_db, read_only=True) as store:
        scores = store.query("SELECT run_id, score FROM scores")
    runs = runs.merge(scores, on="run_id")
    for (key, phase), part in table.groupby(["scenario_hash", "obstacle_phase"]):
        assert list(part["rank"]) == [1, 2]
        mine = runs[(runs["scenario_hash"] == key)]
        assert (mine["obstacle_phase"] == phase).all()
        best = mine.sort_values(["score", "k1", "k2"], ascending=[False, True, True]).head(2)
        pairs = list(zip(part["k1"], part["k2"], strict=True))
        assert pairs == list(zip(best["k1"], best["k2"], strict=True))
    out = tmp_path / "family.csv"
    result = runner.invoke(
        app, ["dataset", "--db", str(family_db), "--top-k", "2", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    back = read_dataset(out)
    pd.testing.assert_frame_equal(back, table)
    write_dataset(table, tmp_path / "family.parquet")
    pd.testing.assert_frame_equal(read_dataset(tmp_path / "family.parquet"), table)


def test_dataset_of_one_point_of_a_family_is_the_single_scenario_table(family_db: Path):
    with Store.open(family_db, read_only=True) as store:
        key = str(store.runs_frame()["scenario_hash"].iloc[0])
        table = top_k(store, k=3, scenario_hash=key)
    assert list(table.columns) == list(DATASET_COLUMNS)


def test_a_single_scenario_database_gives_todays_table(smoke_db: Path, tmp_path: Path):
    db = tmp_path / "smoke.sqlite"  # the session's smoke database is shared: score a copy
    shutil.copy(smoke_db, db)
    with Store.open(db) as store:
        write_scores(store)
        table = top_k(store, k=2)
        assert list(store.runs_frame().columns) == list(RUN_COLUMNS)
    assert list(table.columns) == list(DATASET_COLUMNS) == ["r_o", "k1", "k2", "score", "rank"]


def test_feature_names_of_the_grid_are_the_stored_columns(family_file: Path, family_db: Path):
    with Store.open(family_db, read_only=True) as store:
        stored = tuple(store.feature_frame().columns)
    assert stored == feature_names(load_grid(str(family_file))) == ("obstacle_phase",)


def test_a_bad_family_is_refused_before_the_database_exists(tmp_path: Path):
    grid = tmp_path / "bad.toml"
    grid.write_text(
        "[grid]\nr_o = [0.2]\nk1 = [10]\nk2 = [10]\n[grid.scenario]\nt_move = [10, 14]\n",
        encoding="utf-8",
    )
    db = tmp_path / "never.sqlite"
    result = runner.invoke(app, ["run", "--grid", str(grid), "--db", str(db)])
    assert result.exit_code == 2
    assert "t_move = 14.0" in result.output and "at least t_move" in result.output
    assert not db.exists()


def _version_2_copy(source: Path, target: Path) -> None:
    """A database as schema version 2 left it: no scenario_features table (nor the tables of
    later versions)."""
    shutil.copy(source, target)
    with sqlite3.connect(target) as connection:
        connection.execute("DROP TABLE scenario_features")
        connection.execute("DROP TABLE trajectory_checksums")
        connection.execute("DROP TABLE plant_samples")
        connection.execute("DROP TABLE robust_scores")
        connection.execute("ALTER TABLE scores DROP COLUMN margin")
        connection.execute("UPDATE meta SET value = '2' WHERE key = 'schema_version'")
    connection.close()


def test_a_version_2_database_is_read_as_it_is_and_upgraded_for_writing(
    smoke_db: Path, tmp_path: Path
):
    db = tmp_path / "v2.sqlite"
    _version_2_copy(smoke_db, db)
    before = db.read_bytes()
    with Store.open(db, read_only=True) as store:
        assert list(store.runs_frame().columns) == list(RUN_COLUMNS)
        assert store.feature_frame().empty
    assert db.read_bytes() == before
    with Store.open(db) as store:  # its first write upgrades it
        store.add_scenario(Scenario())
    with sqlite3.connect(db) as connection:
        (version,) = connection.execute(
            "SELECT value FROM meta WHERE key = 'schema_version'"
        ).fetchone()
        tables = {r[0] for r in connection.execute("SELECT name FROM sqlite_master")}
    connection.close()
    assert version == expected_schema_version() == "5" and "scenario_features" in tables


def test_an_impossible_point_is_named_and_refused_before_the_database_exists(tmp_path: Path):
    grid = tmp_path / "big.toml"
    grid.write_text(
        "[grid]\nr_o = [0.05, 0.6]\nk1 = [10]\nk2 = [10]\n"
        "[grid.scenario]\nobstacle_phase = [0.5, 0.3]\n",
        encoding="utf-8",
    )
    db = tmp_path / "never.sqlite"
    result = runner.invoke(app, ["run", "--grid", str(grid), "--db", str(db)])
    assert result.exit_code == 2
    # at phase 0.3 the obstacle of r_o = 0.6 m contains the start pose (0.638 m from tool0)
    assert "scenario point (obstacle_phase = 0.3)" in result.output
    assert "already contains the start pose" in result.output
    assert not db.exists()


def _ranked(*hashes: str) -> pd.DataFrame:
    rows = [
        {
            "r_o": 0.2,
            "k1": 10.0 + i,
            "k2": 10.0,
            "score": 1.0 - 0.1 * i,
            "rank": i + 1,
            "scenario_hash": h,
        }
        for h in hashes
        for i in range(2)
    ]
    return pd.DataFrame(rows)


def test_scenarios_without_every_feature_are_left_out_with_a_warning(
    caplog: pytest.LogCaptureFixture,
):
    features = pd.DataFrame(
        {"obstacle_phase": [0.4, 0.6, np.nan], "t_move": [7.0, 7.0, 10.0]},
        index=pd.Index(["a", "b", "c"], name="scenario_hash"),
    )
    with caplog.at_level("WARNING"):
        table = family_table(_ranked("paper", "b", "a", "c"), features)
    assert list(table["scenario_hash"]) == ["a", "a", "b", "b"]  # by features, then hash
    assert list(table.columns) == [
        "r_o",
        "obstacle_phase",
        "t_move",
        "scenario_hash",
        "k1",
        "k2",
        "score",
        "rank",
    ]
    assert "2 scenario(s) without every feature column" in caplog.text
    assert "c, paper" in caplog.text
    with pytest.raises(StoreError, match="no scenario point"):
        family_table(_ranked("paper"), features)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"scenario_hash": ["", "a"]}, "non-empty strings"),
        ({"obstacle_phase": [np.nan, 0.4]}, "obstacle_phase has 1 missing"),
        ({"obstacle_phase": ["x", 0.4]}, "obstacle_phase has 1 missing"),
    ],
)
def test_a_bad_family_table_is_refused(change: dict[str, list[Any]], match: str):
    table = pd.DataFrame(
        {
            "r_o": [0.2, 0.2],
            "obstacle_phase": [0.6, 0.4],
            "scenario_hash": ["b", "a"],
            "k1": [1.0, 2.0],
            "k2": [3.0, 4.0],
            "score": [0.9, 0.8],
            "rank": [1, 1],
        }
    )
    for column, values in change.items():
        table[column] = values
    with pytest.raises(ConfigError, match=match):
        validate_dataset(table)
