"""The local grid of validate and the simulated cross-validation, against direct computations;
validate's runs go through the sweep engine into the database, as held-out runs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario, scenario_hash
from cbfsweep.core.simulate import Simulator
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.cross_validation import FitSettings
from cbfsweep.pipeline.dataset import top_k
from cbfsweep.pipeline.grids import Grid
from cbfsweep.pipeline.surrogate import GainModel, fit_model
from cbfsweep.pipeline.sweep import Execution, run_sweep
from cbfsweep.pipeline.validate import (
    HeldOut,
    leave_one_scenario_out,
    local_grid,
    simulate_held_out,
    simulated_cv,
    validate_in_database,
)
from cbfsweep.results import score
from cbfsweep.results.score import (
    HELD_OUT_SWEEP_PREFIX,
    judged_runs,
    normalised_scores,
    write_scores,
)
from cbfsweep.results.store import Store

runner = CliRunner()
#: The model of each leave-one-scenario-out fold, and its held-out runs (one job, gains 10-100).
MLP = FitSettings("mlp")
HELD_OUT = HeldOut((10.0, 100.0), jobs=1)


@pytest.fixture()
def swept_db(smoke_db: Path, tmp_path: Path) -> Path:
    """A scored copy of the session's smoke sweep (database and trajectory folder)."""
    path = tmp_path / smoke_db.name
    shutil.copy(smoke_db, path)
    folder = smoke_db.with_name(f"{smoke_db.name}-trajectories")
    shutil.copytree(folder, path.with_name(folder.name))
    with Store.open(path) as store:
        write_scores(store)
    return path


def test_local_grid_is_the_multiplicative_neighbourhood():
    grid = local_grid(10.0, 20.0, factor=2.0)
    assert grid[0] == (10.0, 20.0) and len(grid) == 9 and len(set(grid)) == 9
    assert set(grid) == {(a, b) for a in (5.0, 10.0, 20.0) for b in (10.0, 20.0, 40.0)}


def test_local_grid_is_clipped_without_repeats():
    grid = local_grid(1.0, 100.0, factor=1.5, gain_range=(1.0, 100.0))
    assert grid[0] == (1.0, 100.0)
    rounded = {(round(a, 9), round(b, 9)) for a, b in grid}
    assert len(grid) == 4 and rounded == {
        (1.0, 100.0),
        (1.0, 66.666666667),
        (1.5, 100.0),
        (1.5, 66.666666667),
    }
    with pytest.raises(ConfigError, match="factor"):
        local_grid(1.0, 1.0, factor=1.0)


def test_simulated_cv_scores_the_prediction_among_the_swept_runs(swept_db: Path):
    scenario = Scenario()
    store = Store.open(swept_db)
    sweep = f"{HELD_OUT_SWEEP_PREFIX}test"
    (metrics,) = simulate_held_out(store, scenario, [RunSpec(0.2, 10.0, 10.0)], sweep=sweep, jobs=1)
    swept = pd.DataFrame(
        {
            "r_o": [0.2, 0.2, 0.2, 0.3],
            "good_run": [True, True, False, True],
            "ctrl_effort": [1850.0, 1800.0, 10.0, 1.0],
            "track_sep": [0.9, 2.0, 0.01, 0.01],
        }
    )
    folds = pd.DataFrame({"r_o": [0.2], "k1": [10.0], "k2": [250.0]})  # k2 clipped to 100
    held_out = HeldOut((1.0, 100.0), jobs=1)
    out = simulated_cv(folds, swept, scenario, store=store, sweep=sweep, held_out=held_out)
    assert out["k2"].tolist() == [100.0]
    folds = pd.DataFrame({"r_o": [0.2], "k1": [10.0], "k2": [10.0]})
    (row,) = simulated_cv(
        folds, swept, scenario, store=store, sweep=sweep, held_out=held_out
    ).to_dict(orient="records")
    store.close()
    expected = normalised_scores(
        np.array([1850.0, 1800.0, 10.0, metrics.ctrl_effort]),
        np.array([0.9, 2.0, 0.01, metrics.track_sep]),
        np.array([True, True, False, metrics.good_run]),
    )
    assert row["good_run"] == metrics.good_run and row["outcome"] == metrics.outcome
    assert row["score_vs_grid"] == pytest.approx(expected[-1] / expected.max())


def _held_out_sweeps(db: Path) -> pd.DataFrame:
    with Store.open(db, read_only=True) as store:
        sweeps = store.sweeps_frame()
    return sweeps[sweeps["grid_name"].str.startswith(HELD_OUT_SWEEP_PREFIX)]


def test_validate_stores_its_runs_as_held_out_and_reuses_them(swept_db: Path, monkeypatch):
    with Store.open(swept_db, read_only=True) as store:
        table = top_k(store, 3)
        scenario = store.scenario(store.runs_frame()["scenario_hash"].iloc[0])
    model = fit_model(table, FitSettings("interp"), scenario=scenario)
    first = validate_in_database(swept_db, model, [0.25], jobs=1)
    (sweep,) = _held_out_sweeps(swept_db).itertuples()
    assert sweep.grid_name == f"{HELD_OUT_SWEEP_PREFIX}interp" and sweep.n_runs == 9
    assert sweep.finished_at is not None

    def refuse(self, spec, **kwargs):
        raise AssertionError("a stored run was simulated again")

    monkeypatch.setattr(Simulator, "run", refuse)
    monkeypatch.setattr(Simulator, "run_batch", refuse)
    monkeypatch.setattr(Simulator, "run_planned", refuse)
    again = validate_in_database(swept_db, model, [0.25], jobs=1)
    assert again.as_dict() == first.as_dict()
    assert len(_held_out_sweeps(swept_db)) == 1  # nothing to do: no second sweep row


def _table_after_validate(db: Path, radii: list[float]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The training table before, and after validating a model at ``radii`` and rescoring."""
    with Store.open(db, read_only=True) as store:
        before = top_k(store, 3)
        scenario = store.scenario(store.runs_frame()["scenario_hash"].iloc[0])
    model = fit_model(before, FitSettings("interp"), scenario=scenario)
    validate_in_database(db, model, radii, jobs=1)
    with Store.open(db) as store:
        write_scores(store)  # the held-out runs are scored too, yet never enter the table
        after = top_k(store, 3)
    return before, after


@pytest.mark.xfail(
    not hasattr(score, "grid_gain_range"),
    strict=True,
    reason="the training table counts grid runs only once the ranking owner's score.py / "
    "dataset.py (81bbde7: ranked_runs of the grid runs, score.grid_gain_range) is in HEAD",
)
def test_dataset_after_validate_is_the_same_table(swept_db: Path):
    before, after = _table_after_validate(swept_db, [0.25])
    pd.testing.assert_frame_equal(after, before)


@pytest.mark.xfail(
    strict=True,
    reason="score normalises over every run of (scenario, r_o), so held-out runs at a training "
    "radius change the grid runs' scores (score.py: the ranking owner's rule, issue 10)",
)
def test_dataset_after_validate_at_a_training_radius_is_the_same_table(swept_db: Path):
    before, after = _table_after_validate(swept_db, [0.3])
    pd.testing.assert_frame_equal(after, before)


# --- leave-one-scenario-out on a tiny real family ------------------------------------------

#: Two scenario points (the obstacle a little earlier and later on the path) of a tiny family:
#: r_o ∈ {0.1, 0.3} m × (κ1, κ2) ∈ {(10, 10), (30, 100)} (both good in the smoke sweep), 4 runs
#: per point.
FAMILY_PHASES = (0.45, 0.55)
FAMILY_GRID = Grid("tiny-family", (0.1, 0.3), (10.0, 30.0), (10.0, 100.0), paired=True)


@pytest.fixture(scope="module")
def family(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, pd.DataFrame]:
    """A scored database of the two points' grids and their family table (top 2 of each)."""
    path = tmp_path_factory.mktemp("family") / "family.sqlite"
    parts = []
    with Store.create_or_open(path) as store:
        for phase in FAMILY_PHASES:
            run_sweep(
                store, FAMILY_GRID, Scenario(obstacle_phase=phase), execution=Execution(jobs=2)
            )
        write_scores(store)
        for phase in FAMILY_PHASES:
            key = scenario_hash(Scenario(obstacle_phase=phase))
            part = top_k(store, 2, key)
            part.insert(1, "obstacle_phase", phase)
            part["scenario_hash"] = key
            parts.append(part)
    return path, pd.concat(parts, ignore_index=True)


def _stored_run(store: Store, key: str, r_o: float, k1: float, k2: float) -> pd.Series:
    runs = store.runs_frame()
    match = runs[
        (runs["scenario_hash"] == key)
        & np.isclose(runs["r_o"], r_o)
        & np.isclose(runs["k1"], k1, rtol=1e-12)
        & np.isclose(runs["k2"], k2, rtol=1e-12)
    ]
    assert len(match) == 1
    return match.iloc[0]


def test_leave_one_scenario_out_simulates_each_held_out_point(family, monkeypatch):
    path, table = family
    with Store.open(path) as store:
        folds = leave_one_scenario_out(table, store, MLP, HELD_OUT)
        keys = list(dict.fromkeys(folds["scenario_hash"]))
        assert len(folds) == 4 and len(keys) == 2
        for row in folds.to_dict(orient="records"):
            key = row["scenario_hash"]
            # the gains are those of a model fitted on the other point only
            rest = table[table["scenario_hash"] != key]
            model = fit_model(
                rest,
                FitSettings("mlp"),
                gain_range=(10.0, 100.0),
                features=("r_o", "obstacle_phase"),
            )
            raw = model.predict_raw(np.array([[row["r_o"], row["obstacle_phase"]]]))[0][0]
            np.testing.assert_allclose([row["k1"], row["k2"]], np.clip(raw, 10.0, 100.0))
            assert row["obstacle_phase"] == store.scenario(key).obstacle_phase
            # the run was simulated in the held-out point's scenario and stored
            run = _stored_run(store, key, row["r_o"], row["k1"], row["k2"])
            assert bool(run["good_run"]) == row["good_run"] and run["status"] == row["outcome"]
            # its regret against the point's grid runs of that radius, scored together
            grid = judged_runs(store, scenario_hash=key, grid_only=True)
            grid = grid[np.isclose(grid["r_o"], row["r_o"])]
            assert len(grid) == row["grid_runs"] == 2
            scores = normalised_scores(
                np.append(grid["ctrl_effort"].to_numpy(float), run["ctrl_effort"]),
                np.append(grid["track_sep"].to_numpy(float), run["track_sep"]),
                np.append(grid["good_run"].to_numpy(bool), bool(run["good_run"])),
            )
            assert row["score"] == pytest.approx(scores[-1])
            assert row["grid_best"] == pytest.approx(scores[:-1].max()) and row["grid_best"] > 0
            assert row["regret"] == pytest.approx(1 - scores[-1] / scores[:-1].max())
            assert row["score_gap"] == pytest.approx(scores[:-1].max() - scores[-1])
            assert row["good_run"] == (row["score"] > 0)
        sweeps = store.sweeps_frame()
    loso_sweeps = sweeps[sweeps["grid_name"] == f"{HELD_OUT_SWEEP_PREFIX}mlp:loso"]
    assert len(loso_sweeps) == 2  # one per held-out point (one scenario per sweep)

    def refuse(self, spec, **kwargs):
        raise AssertionError("a stored run was simulated again")

    monkeypatch.setattr(Simulator, "run", refuse)
    monkeypatch.setattr(Simulator, "run_batch", refuse)
    monkeypatch.setattr(Simulator, "run_planned", refuse)
    with Store.open(path) as store:
        again = leave_one_scenario_out(table, store, MLP, HELD_OUT)
    pd.testing.assert_frame_equal(again, folds)


def test_leave_one_scenario_out_refuses_what_it_cannot_hold_out(family):
    path, table = family
    with Store.open(path) as store:
        with pytest.raises(ConfigError, match="scenario_hash column"):
            leave_one_scenario_out(table.drop(columns="scenario_hash"), store)
        one = table[table["scenario_hash"] == table["scenario_hash"].iloc[0]]
        with pytest.raises(ConfigError, match="at least two scenario points"):
            leave_one_scenario_out(one, store)
        wrong = table.assign(obstacle_phase=table["obstacle_phase"] + 0.01)
        with pytest.raises(ConfigError, match="the table gives obstacle_phase"):
            leave_one_scenario_out(wrong, store)


def test_train_loso_and_predict_from_the_command_line(family, tmp_path: Path):
    path, table = family
    dataset = tmp_path / "family.csv"
    table.to_csv(dataset, index=False)
    model = tmp_path / "gains.skops"
    args = ["train", "--dataset", str(dataset), "--out", str(model), "--db", str(path)]
    result = runner.invoke(app, [*args, "--loso", "--jobs", "1", "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    summary = payload["loso"]
    assert summary["points"] == 2 and summary["runs"] == len(payload["loso_folds"]) == 4
    assert summary["good"] == sum(row["good_run"] for row in payload["loso_folds"])
    meta = GainModel.load(model).metadata
    assert meta.features == ("r_o", "obstacle_phase") and meta.loso == summary
    first = table.sort_values(["obstacle_phase", "r_o"])["scenario_hash"].iloc[0]
    assert meta.scenario_hash == first and meta.cv is None
    # the interface that must hold: predict at a scenario of the family, simulated
    scenario = tmp_path / "phase.toml"
    scenario.write_text("[scenario]\nobstacle_phase = 0.5\n")
    result = runner.invoke(
        app,
        [
            *("predict", "--model", str(model), "--r-o", "0.2"),
            *("--scenario", str(scenario), "--simulate", "--json"),
        ],
    )
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert {"k1", "k2", "good_run", "ctrl_effort", "track_sep"} <= set(out)
    assert out["features"] == {"obstacle_phase": 0.5} and out["scenario_hash"] == first
    # a scenario that differs from the family in a field the model did not learn is refused
    scenario.write_text("[scenario]\nobstacle_phase = 0.5\nkp = 90.0\n")
    result = runner.invoke(
        app, ["predict", "--model", str(model), "--r-o", "0.2", "--scenario", str(scenario)]
    )
    assert result.exit_code == 2 and "kp" in result.stderr
