"""The local grid of validate and the simulated cross-validation, against direct computations;
validate's runs go through the sweep engine into the database, as held-out runs."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.core.simulate import Simulator
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.dataset import top_k
from cbfsweep.pipeline.surrogate import fit_model
from cbfsweep.pipeline.validate import (
    local_grid,
    simulate_held_out,
    simulated_cv,
    validate_in_database,
)
from cbfsweep.results import score
from cbfsweep.results.score import HELD_OUT_SWEEP_PREFIX, normalised_scores, write_scores
from cbfsweep.results.store import Store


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
    out = simulated_cv(
        folds, swept, scenario, store=store, sweep=sweep, gain_range=(1.0, 100.0), jobs=1
    )
    assert out["k2"].tolist() == [100.0]
    folds = pd.DataFrame({"r_o": [0.2], "k1": [10.0], "k2": [10.0]})
    (row,) = simulated_cv(
        folds, swept, scenario, store=store, sweep=sweep, gain_range=(1.0, 100.0), jobs=1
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
    model = fit_model(table, "interp", scenario=scenario)
    first = validate_in_database(swept_db, model, [0.25], jobs=1)
    (sweep,) = _held_out_sweeps(swept_db).itertuples()
    assert sweep.grid_name == f"{HELD_OUT_SWEEP_PREFIX}interp" and sweep.n_runs == 9
    assert sweep.finished_at is not None

    def refuse(self, spec):
        raise AssertionError("a stored run was simulated again")

    monkeypatch.setattr(Simulator, "run", refuse)
    again = validate_in_database(swept_db, model, [0.25], jobs=1)
    assert again.as_dict() == first.as_dict()
    assert len(_held_out_sweeps(swept_db)) == 1  # nothing to do: no second sweep row


def _table_after_validate(db: Path, radii: list[float]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The training table before, and after validating a model at ``radii`` and rescoring."""
    with Store.open(db, read_only=True) as store:
        before = top_k(store, 3)
        scenario = store.scenario(store.runs_frame()["scenario_hash"].iloc[0])
    model = fit_model(before, "interp", scenario=scenario)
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
