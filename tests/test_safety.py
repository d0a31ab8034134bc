"""score --safety: which collision makes a run not good, stored with the scores and followed by
the training table."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.exceptions import ConfigError
from cbfsweep.results.score import safe_mask, score_frame
from cbfsweep.results.store import Store

runner = CliRunner()


def _runs() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "status": ["good", "good", "good", "collided"],
            "good_run": [True, True, True, False],
            "collided_arm": [False, True, False, True],
            "min_clearance_mesh": [0.02, 0.01, -0.01, -0.2],
            "ctrl_effort": [10.0, 11.0, 12.0, 9.0],
            "track_sep": [1.0, 1.0, 1.0, 1.0],
            "r_o": [0.2] * 4,
            "scenario_hash": ["a"] * 4,
        }
    )


def test_each_safety_rule_leaves_out_its_collisions():
    runs = _runs()
    assert safe_mask(runs, "ee").all()
    assert list(safe_mask(runs, "arm")) == [True, False, True, False]
    assert list(safe_mask(runs, "mesh")) == [True, True, False, False]
    for safety, good in (("ee", 3), ("arm", 2), ("mesh", 2)):
        assert int((score_frame(runs, safety=safety) > 0).sum()) == good
    # the scores are normalised over the runs that stay good
    assert score_frame(runs, safety="arm").iloc[0] == 1.0


def test_a_rule_needs_its_metric():
    runs = _runs().assign(min_clearance_mesh=float("nan"))
    with pytest.raises(ConfigError, match="needs min_clearance_mesh"):
        safe_mask(runs, "mesh")
    with pytest.raises(ConfigError, match="safety must be one of"):
        safe_mask(runs, "elbow")


def test_score_safety_mesh_changes_the_training_table(smoke_db: Path, tmp_path: Path):
    db = tmp_path / "smoke.sqlite"
    shutil.copy(smoke_db, db)
    folder = Store.open(smoke_db, read_only=True).trajectory_dir
    shutil.copytree(folder, db.with_name(f"{db.name}-trajectories"))
    done = runner.invoke(app, ["score", "--db", str(db), "--safety", "mesh", "--json"])
    assert done.exit_code == 0, done.output
    assert json.loads(done.stdout)["safety"] == "mesh"
    table = tmp_path / "top.csv"
    made = runner.invoke(app, ["dataset", "--db", str(db), "--top-k", "3", "--out", str(table)])
    assert made.exit_code == 0, made.output
    with Store.open(db, read_only=True) as store:
        runs = store.runs_frame().set_index("run_id")
    chosen = pd.read_csv(table)
    for row in chosen.itertuples():
        match = runs[(runs["r_o"] == row.r_o) & (runs["k1"] == row.k1) & (runs["k2"] == row.k2)]
        assert (match["min_clearance_mesh"] >= 0).all()
