"""``cbfsweep report --family DIR``: the family's section, from a tiny real family.

The family (two obstacle phases, two radii, 3 × 3 gains, a short motion) is built by search,
a model trained on it with leave-one-scenario-out simulated (``train --loso``), and the held-out
runs scored by ``cbfsweep loso-regret``; the off-grid file is written by hand (its 196-run grids
are too long for a test) so that the verdicts can be checked both ways.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest
from test_bad_input import assert_one_error_line, run_main
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.render.report_family import (
    OFF_GRID_GOAL,
    REFINED_GOAL,
    FamilyInputs,
    cost_table,
    grid_comparison,
    offgrid_table,
    read_family,
)
from cbfsweep.results.store import Store

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]
TINY = """\
[grid]
name = "tiny-report-family"
r_o = [0.1, 0.15]
k1 = [1, 10, 30]
k2 = [1, 5, 20]

[grid.scenario]
obstacle_phase = [0.4, 0.6]

[scenario]
t_move = 4.0
t_end = 5.0
"""
BUDGET = 3


def invoke(*args: str) -> str:
    result = runner.invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.stdout


def offgrid_file(ratio: float, refined: float) -> dict:
    point = {
        "obstacle_phase": 0.42,
        "t_move": 4.0,
        "t_end": 5.0,
        "r_o": 0.2,
        "k1": 12.0,
        "k2": 6.0,
        "good_run": True,
        "ratio": ratio,
        "refined_k1": 10.0,
        "refined_k2": 5.0,
        "refined_good_run": True,
        "refined_ratio": refined,
        "simulations": 8,
        "grid_best_k1": 10.0,
        "grid_best_k2": 5.0,
    }
    return {"refine": 8, "points": [point, {**point, "obstacle_phase": 0.55}]}


@pytest.fixture(scope="module")
def family_dir(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("family")
    grid = folder / "tiny.toml"
    grid.write_text(TINY)
    db = folder / "family.sqlite"
    build = invoke(
        "build-dataset", "--family", str(grid), "--db", str(db), "--out", str(folder / "t.csv"),
        "--budget", str(BUDGET), "--json",
    )  # fmt: skip
    (folder / "build.json").write_text(build)
    train = invoke(
        "train", "--dataset", str(folder / "t.csv"), "--out", str(folder / "gains.skops"),
        "--top-ranks", "1", "--db", str(db), "--loso", "--jobs", "1", "--json",
    )  # fmt: skip
    (folder / "train_mlp.json").write_text(train)
    regret = invoke(
        "loso-regret", "--train-json", str(folder / "train_mlp.json"), "--db", str(db), "--json"
    )
    (folder / "loso_mlp.json").write_text(regret)
    return folder, db


def test_report_of_a_family(family_dir: tuple[Path, Path], tmp_path: Path) -> None:
    folder, db = family_dir
    (folder / "offgrid.json").write_text(json.dumps(offgrid_file(0.95, 0.98)))
    out = tmp_path / "report"
    invoke("report", "--db", str(db), "--out", str(out), "--family", str(folder))
    md = (out / "report.md").read_text()
    assert (out / "index.html").is_file() and (out / "family_gains.png").stat().st_size > 1000
    build = json.loads((folder / "build.json").read_text())
    # the cost: what build-dataset spent, never more than its budget, against 2 x 9 grid runs
    with Store.open(db, read_only=True) as store:
        stored = len(store.runs_frame())
    assert build["grid_runs"] == 2 * 2 * 9
    assert 0 < build["simulations"] <= 2 * 2 * BUDGET
    cost = cost_table(build)
    assert cost["simulations"].iloc[0] == build["simulations"]
    assert stored >= build["simulations"]  # plus the held-out runs of leave-one-scenario-out
    assert f"| {build['simulations']} | 36 |" in md
    # each point's answer, and leave-one-scenario-out per point with a regret in [0, 1]
    inputs = read_family(folder)
    loso = pd.DataFrame(inputs.loso["mlp"]["folds"])
    assert len(loso) == 4 and set(loso["obstacle_phase"]) == {0.4, 0.6}
    for regret, good in zip(loso["regret"], loso["good_run"], strict=True):
        assert 0.0 <= regret <= 1.0 + 1e-12
        assert good or math.isclose(regret, 1.0)  # a run that is not good scores 0
    assert "Family: leave-one-scenario-out per point" in md
    assert "Goal 1 (every prediction a good run, score ≥ 0.9 of the grid's best): met" in md
    assert "Goal 2 (--refine 8 ≥ 0.97): met" in md


def test_offgrid_verdicts_follow_the_figures() -> None:
    _, verdict = offgrid_table(offgrid_file(OFF_GRID_GOAL - 0.05, REFINED_GOAL + 0.01))
    assert "Goal 1" in verdict and "not met (worst 0.850)" in verdict
    assert "Goal 2 (--refine 8 ≥ 0.97): met" in verdict
    bad = offgrid_file(0.95, 0.99)
    bad["points"][1]["good_run"] = False
    _, verdict = offgrid_table(bad)
    assert "score ≥ 0.9 of the grid's best): not met" in verdict


def test_a_folder_without_build_json_is_refused(
    family_dir: tuple[Path, Path], tmp_path: Path
) -> None:
    _, db = family_dir
    (tmp_path / "empty").mkdir()
    out = tmp_path / "r"
    code, _, err = run_main(
        ["report", "--db", str(db), "--out", str(out), "--family", str(tmp_path / "empty")]
    )
    assert_one_error_line(code, err, "no build.json")
    assert not out.exists()


def test_grid_comparison_verdict_follows_the_regrets(tmp_path: Path) -> None:
    def loso(mean: float) -> dict:
        return {"loso": {"runs": 45, "good": 45, "regret_mean": mean, "regret_max": 2 * mean}}

    inputs = FamilyInputs(tmp_path, build={}, grid_loso=loso(0.020), search_vs_grid=loso(0.029))
    table = grid_comparison(inputs)
    assert table is not None and list(table["table"]) == ["brute-force grid", "search-built"]
    assert table.iloc[1, -1] == "met"  # 0.9 points worse: within one point
    inputs.search_vs_grid = loso(0.031)
    assert grid_comparison(inputs).iloc[1, -1] == "not met"  # type: ignore[union-attr]
    inputs.grid_loso = None
    assert grid_comparison(inputs) is None


def test_report_with_a_family_model_predicts_in_the_reports_scenario(
    family_dir: tuple[Path, Path], tmp_path: Path
) -> None:
    """``report --model`` of a model trained on a family table feeds it the drawn scenario's
    features (here obstacle_phase) for Figures 3 and 4 instead of failing on r_o alone."""
    folder, _ = family_dir
    db = tmp_path / "grid.sqlite"  # the family's grid runs (the report draws grid runs)
    invoke("run", "--grid", str(folder / "tiny.toml"), "--db", str(db))
    out = tmp_path / "report"
    model = str(folder / "gains.skops")
    invoke("report", "--db", str(db), "--out", str(out), "--model", model, "--model", model,
           "--predicted-radii", "0.12")  # fmt: skip
    md = (out / "report.md").read_text()
    assert (out / "fig3_predicted.png").stat().st_size > 1000
    assert (out / "fig4_models.png").stat().st_size > 1000
    assert "Figure 3" in md
