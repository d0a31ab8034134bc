"""The family checks of ``cbfsweep offgrid | loso-regret | grid-partial | grid-subset``: the
point files, the score against a grid, and the refusals before any database is read.

The commands themselves run on a real family in tests/test_report_family.py (loso-regret) and
in ``make family``; a point's 196-run grid is too long for a test.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_bad_input import assert_one_error_line, run_main

from cbfsweep.core.config import load_scenario
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.grids import PAPER_GAINS, load_grid
from cbfsweep.results.score import normalised_scores
from cbfsweep.search.family_regret import complete_points
from cbfsweep.search.offgrid import (
    OFF_GRID_POINTS,
    OffGridPoint,
    scored_with_grid,
    write_point_files,
)

FAMILY = Path(__file__).resolve().parents[1] / "docs/grids/family.toml"
DATA = Path(__file__).resolve().parent / "data"


def test_a_points_files_are_its_scenario_and_the_paper_gains_at_its_radius(
    tmp_path: Path,
) -> None:
    point = OffGridPoint(0.42, 8.5, 0.27)
    scenario_file, grid_file = write_point_files(tmp_path, point)
    assert scenario_file.name == "phase0.42_tmove8.5_ro0.27.toml"
    grid = load_grid(str(grid_file))
    assert grid.radii == (0.27,) and grid.k1s == PAPER_GAINS and grid.k2s == PAPER_GAINS
    assert len(grid.specs()) == 196
    for path in (scenario_file, grid_file):
        scenario = load_scenario(path)
        assert (scenario.obstacle_phase, scenario.t_move, scenario.t_end) == (0.42, 8.5, 10.5)


def test_the_default_points_lie_inside_the_family_and_off_its_grid() -> None:
    radii = tomllib.loads(FAMILY.read_text())["grid"]["r_o"]
    for point in OFF_GRID_POINTS:
        assert min(radii) < point.r_o < max(radii)
        assert point.r_o not in radii
        assert 0.3 < point.obstacle_phase < 0.7 and 7 < point.t_move < 14


def grid(effort: list[float], track_sep: list[float], good: list[bool]) -> pd.DataFrame:
    n = len(effort)
    return pd.DataFrame(
        {
            "ctrl_effort": effort,
            "track_sep": track_sep,
            "good_run": good,
            "k1": np.arange(1.0, n + 1),
            "k2": np.arange(10.0, 10 + n),
        }
    )


def test_a_run_is_scored_together_with_the_grid_and_divided_by_its_best() -> None:
    runs = grid([10.0, 20.0, 5.0], [1.0, 0.5, 0.1], [True, True, False])
    as_good_as_the_best = {"ctrl_effort": 10.0, "track_sep": 1.0, "good_run": True}
    scored = scored_with_grid(runs, as_good_as_the_best)
    assert scored["best_k1"] == 1.0 and scored["best_k2"] == 10.0
    assert math.isclose(scored["ratio"], 1.0, rel_tol=1e-12)
    better = scored_with_grid(runs, {"ctrl_effort": 5.0, "track_sep": 0.25, "good_run": True})
    # the run sets both minima: each good grid run scores 0.5·5/10 + 0.5·0.25/1 = 0.375
    assert math.isclose(better["grid_best"], 0.375, rel_tol=1e-12)
    assert math.isclose(better["ratio"], 1.0 / 0.375, rel_tol=1e-12)
    scores = normalised_scores(
        np.array([10.0, 20.0, 5.0, 12.0]),
        np.array([1.0, 0.5, 0.1, 0.7]),
        np.array([True, True, False, True]),
    )
    middle = scored_with_grid(runs, {"ctrl_effort": 12.0, "track_sep": 0.7, "good_run": True})
    assert math.isclose(middle["ratio"], scores[-1] / scores[:-1].max(), rel_tol=1e-12)
    bad = scored_with_grid(runs, {"ctrl_effort": 1.0, "track_sep": 0.01, "good_run": False})
    assert bad["ratio"] == 0.0


def test_a_point_count_below_one_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="radii must be ≥ 1"):
        complete_points(tmp_path / "none.sqlite", 0)


@pytest.mark.parametrize(
    "content, said",
    [
        ("{}", "loso_folds"),
        ('{"loso_folds": [{"scenario_hash": "a", "r_o": "0.1"}]}', "r_o"),
        ("[1, 2", "not valid JSON"),
    ],
)
def test_loso_regret_refuses_a_file_that_train_does_not_write(
    tmp_path: Path, content: str, said: str
) -> None:
    path = tmp_path / "train.json"
    path.write_text(content)
    code, _, err = run_main(["loso-regret", "--train-json", str(path), "--db", str(tmp_path / "x")])
    assert_one_error_line(code, err, said)
    assert not (tmp_path / "x").exists()


def test_grid_partial_refuses_a_build_file_without_its_searches(tmp_path: Path) -> None:
    build = tmp_path / "build.json"
    build.write_text(json.dumps({"per_search": [{"r_o": 0.1}]}))
    train = tmp_path / "train.json"
    train.write_text(json.dumps({"loso_folds": []}))
    code, _, err = run_main(
        ["grid-partial", "--build-json", str(build), "--train-json", str(train),
         "--db", str(tmp_path / "a"), "--grid-db", str(tmp_path / "b")]
    )  # fmt: skip
    assert_one_error_line(code, err, "scenario_hash")


def test_offgrid_refuses_a_missing_model_before_it_sweeps(tmp_path: Path) -> None:
    db = tmp_path / "offgrid.sqlite"
    code, _, err = run_main(
        ["offgrid", "--model", str(tmp_path / "none.skops"), "--db", str(db),
         "--dir", str(tmp_path / "points")]
    )  # fmt: skip
    assert_one_error_line(code, err, "none.skops")
    assert not db.exists() and not (tmp_path / "points").exists()


def test_offgrid_refuses_a_folder_that_is_a_file_before_it_opens_the_database(
    tmp_path: Path,
) -> None:
    (tmp_path / "points").write_text("")
    db = tmp_path / "offgrid.sqlite"
    code, _, err = run_main(
        ["offgrid", "--model", str(DATA / "old_model_interp.skops"), "--db", str(db),
         "--dir", str(tmp_path / "points")]
    )  # fmt: skip
    assert_one_error_line(code, err, "--dir", "not a folder")
    assert not db.exists()
