"""Arms other than the UR10 end to end: simulate, run (stored), export and report.

Short runs (2 s) of the Panda (9 joints with its fingers) and the UR5: the trajectory columns,
their units and the figures' labels come from each robot's joint count.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.metrics import trajectory_columns
from cbfsweep.results.store import Store

pytestmark = pytest.mark.slow
runner = CliRunner()

#: joint count, scenario lines, gains (the Panda goes around the obstacle with κ1 ≈ 40, κ2 ≈ 10)
ROBOTS = {
    "panda": (
        9,
        "q0 = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, 0.0, 0.0]\nframe = 'panda_hand'\n",
        "k1 = [20, 40, 70]\nk2 = [5, 10, 20]\n",
    ),
    "ur5": (6, "", "k1 = [1, 10, 100]\nk2 = [1, 10, 100]\n"),
}


def _grid(tmp_path: Path, robot: str) -> Path:
    path = tmp_path / f"{robot}.toml"
    path.write_text(
        f"[grid]\nr_o = [0.05, 0.1]\n{ROBOTS[robot][2]}"
        f"[scenario]\nrobot = '{robot}'\nt_end = 2.0\nt_move = 1.5\n{ROBOTS[robot][1]}"
    )
    return path


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_an_arm_runs_stores_exports_and_reports(robot: str, tmp_path: Path):
    nv = ROBOTS[robot][0]
    grid, db = _grid(tmp_path, robot), tmp_path / f"{robot}.sqlite"
    done = runner.invoke(app, ["run", "--grid", str(grid), "--db", str(db), "--json"])
    assert done.exit_code == 0, done.output
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["total"] == 18 and summary["failed"] == 0
    with Store.open(db, read_only=True) as store:
        runs = store.runs_frame()
        trajectory = store.trajectory(str(runs["run_id"].iloc[0]))
    assert list(trajectory.columns) == list(trajectory_columns(nv))
    finite = runs["finite"].fillna(False).astype(bool)
    assert finite.any() and runs.loc[finite, "min_clearance_mesh"].notna().all()  # measured
    out = tmp_path / "traj.csv"
    exported = runner.invoke(
        app, ["export", "--db", str(db), "--run-id", str(runs["run_id"].iloc[0]), "--out", str(out)]
    )
    assert exported.exit_code == 0, exported.output
    assert list(pd.read_csv(out).columns) == list(trajectory_columns(nv))
    assert runner.invoke(app, ["score", "--db", str(db)]).exit_code == 0
    report = runner.invoke(app, ["report", "--db", str(db), "--out", str(tmp_path / "report")])
    assert report.exit_code == 0, report.output
    assert (tmp_path / "report" / "index.html").is_file()
