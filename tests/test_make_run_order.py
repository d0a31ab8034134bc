"""make run scores after its held-out validation runs, so its report has no unscored run.

The pipeline's order (``make -n pipeline``), and what the second score does to a database whose
grid was scored before ``validate`` added runs: the held-out runs get their scores, the grid's
stay bit for bit what ``dataset`` and ``train`` read, and the report's score note no longer says
that runs were added after the last score.
"""

from __future__ import annotations

import itertools
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest
from test_search_oracle import GAINS, RADII, write_sweep
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.render.report_source import score_source
from cbfsweep.results.score import HELD_OUT_SWEEP_PREFIX, judged_runs
from cbfsweep.results.store import Store

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()
#: Off the grid's radii (0.2 and 0.3 m), as make run's VALIDATE_RADII are off its grid's.
HELD_OUT_RADIUS = 0.25


@pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")
@pytest.mark.parametrize("grid", ["paper", "smoke"])
def test_make_run_scores_after_validate_and_before_the_report(grid: str) -> None:
    dry = subprocess.run(
        ["make", "--no-print-directory", "-n", "pipeline", f"GRID={grid}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    commands = [
        line.split("cbfsweep ", 1)[1].split()[0]
        for line in dry.stdout.splitlines()
        if "/cbfsweep " in line
    ]
    validate = commands.index("validate")
    scores = [i for i, name in enumerate(commands) if name == "score"]
    assert scores and scores[0] < commands.index("dataset"), commands
    assert any(validate < i < commands.index("report") for i in scores), commands


def scores_by_run(db: Path) -> pd.Series:
    with Store.open(db, read_only=True) as store:
        return judged_runs(store).set_index("run_id")["score"].sort_index()


def test_a_second_score_scores_the_held_out_runs_and_keeps_the_grid_s(tmp_path: Path) -> None:
    db = tmp_path / "grid.sqlite"
    scenario = Scenario()
    grid = [RunSpec(r, k1, k2) for r in RADII for k1, k2 in itertools.product(GAINS, GAINS)]
    with Store.create_or_open(db) as store:
        write_sweep(store, "fixture", grid, scenario)
    assert runner.invoke(app, ["score", "--db", str(db)]).exit_code == 0
    grid_scores = scores_by_run(db)

    held_out = [
        RunSpec(HELD_OUT_RADIUS, k1, k2) for k1, k2 in [(5.0, 3.0), (10.0, 5.0), (1.0, 1.0)]
    ]
    with Store.open(db) as store:
        write_sweep(store, f"{HELD_OUT_SWEEP_PREFIX}mlp", held_out, scenario)
        before = score_source(store)
    assert before.unscored == len(held_out)
    assert "added after" in before.note

    assert runner.invoke(app, ["score", "--db", str(db)]).exit_code == 0
    after_scores = scores_by_run(db)
    with Store.open(db, read_only=True) as store:
        after = score_source(store)
    assert after.unscored == 0 and "added after" not in after.note
    assert after_scores.notna().all() and len(after_scores) == len(grid) + len(held_out)
    # the grid's scores: the same bits (minima per scenario and r_o; our own arithmetic)
    assert after_scores.loc[grid_scores.index].equals(grid_scores)
    new = after_scores.drop(grid_scores.index)
    assert (new > 0).sum() == 2 and new.max() == 1.0
