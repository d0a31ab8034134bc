"""``cbfsweep build-dataset``: a family's training table built by real searches."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from test_bad_input import assert_one_error_line, run_main
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import Scenario
from cbfsweep.pipeline.grids import grid_from_file
from cbfsweep.results.store import Store
from cbfsweep.search import Gains, SearchSpace
from cbfsweep.search.build_dataset import (
    FamilyAnswer,
    family_searches,
    make_warm_strategy,
    nearest_finished,
)
from cbfsweep.search.modes import SearchSettings

runner = CliRunner()

#: Two scenario points × one radius × 3 × 3 gains, on a short run of the paper's motion.
TINY = """\
[grid]
name = "tiny-family"
r_o = [0.2]
k1 = [1, 10, 30]
k2 = [1, 5, 20]

[grid.scenario]
obstacle_phase = [0.4, 0.6]

[scenario]
t_move = 4.0
t_end = 5.0
"""
BUDGET = 4
#: The columns ``cbfsweep dataset`` writes for this family.
COLUMNS = ["r_o", "obstacle_phase", "scenario_hash", "k1", "k2", "score", "rank"]


@pytest.fixture(scope="module")
def family(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("family") / "tiny.toml"
    path.write_text(TINY)
    return path


def build(family: Path, db: Path, out: Path, *extra: str) -> dict:
    args = ["build-dataset", "--family", str(family), "--db", str(db), "--out", str(out)]
    result = runner.invoke(app, [*args, "--budget", str(BUDGET), *extra, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def built(family: Path, tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("built")
    db, out = folder / "family.sqlite", folder / "table.csv"
    first = build(family, db, out)
    with Store.open(db, read_only=True) as store:
        runs, sweeps = len(store.runs_frame()), len(store.sweeps_frame())
    table = pd.read_csv(out)
    second = build(family, db, out)
    with Store.open(db, read_only=True) as store:
        after = len(store.runs_frame()), len(store.sweeps_frame())
    return first, second, table, pd.read_csv(out), (runs, sweeps), after


def test_the_table_has_datasets_columns_and_the_features(built) -> None:
    first, _, table, _, _, _ = built
    assert list(table.columns) == COLUMNS == first["columns"]
    assert sorted(table["obstacle_phase"].unique()) == [0.4, 0.6]
    assert table["scenario_hash"].nunique() == 2
    for _, part in table.groupby("scenario_hash"):
        assert list(part["rank"]) == list(range(1, len(part) + 1))
        assert part["score"].is_monotonic_decreasing and (part["score"] > 0).all()
    assert (table["r_o"] == 0.2).all()


def test_budget_and_cost_against_the_brute_force_grid(built) -> None:
    first, _, _, _, (runs, _), _ = built
    assert first["grid_runs"] == 2 * 1 * 9 and first["gain_pairs"] == 9
    assert first["searches"] == 2 and first["points"] == 2 and first["radii"] == 1
    assert all(s["simulations"] <= BUDGET for s in first["per_search"])
    assert first["simulations"] == sum(s["simulations"] for s in first["per_search"])
    assert first["new_runs"] == first["simulations"] == runs  # every simulation stored
    assert first["fraction"] == pytest.approx(first["simulations"] / first["grid_runs"])
    keys = {"strategy", "warm_start", "budget", "top_k", "features", "rows", "out", "not_good"}
    assert keys <= set(first)


def test_a_rerun_spends_no_simulation_and_writes_the_same_table(built) -> None:
    first, second, table, again, before, after = built
    assert second["new_runs"] == 0 and second["simulations"] == first["simulations"]
    assert after == before  # no run and no sweeps row added
    pd.testing.assert_frame_equal(table, again)


def test_the_second_point_starts_from_the_first(built) -> None:
    first, *_ = built
    one, two = first["per_search"]
    assert one["warm_from"] is None and two["warm_from"] == 0
    assert (two["warm_k1"], two["warm_k2"]) == (one["k1"], one["k2"])


def test_nearest_finished_neighbour_in_scaled_feature_space(family: Path) -> None:
    grid = grid_from_file(family)
    searches = family_searches(grid, Scenario(t_move=4.0, t_end=5.0))
    assert [s.position for s in searches] == [(0.0, 0.0), (1.0, 0.0)]  # r_o constant: 0

    class Found:
        found_good = True

    answer = FamilyAnswer(searches[0], Found())  # type: ignore[arg-type]
    assert nearest_finished(searches[1], [answer]) is answer
    Found.found_good = False
    assert nearest_finished(searches[1], [answer]) is None  # only good answers warm-start


def test_each_strategy_starts_from_the_warm_gains() -> None:
    space, warm = SearchSpace(1.0, 100.0), Gains(41.0, 11.0)
    greedy = make_warm_strategy(SearchSettings("greedy"), space, warm)
    assert greedy.ask() == Gains(31.0, 1.0)  # one κ1 row below the warm gains, κ2 from 1
    assert make_warm_strategy(SearchSettings("greedy"), space, None).ask() == Gains(1.0, 1.0)
    for name in ("random", "tpe", "cmaes"):
        strategy = make_warm_strategy(SearchSettings(name, budget=5), space, warm)
        assert strategy.ask() == warm, name


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--top-k", "0"], "--top-k"),
        (["--strategy", "annealing"], "annealing"),
        (["--warm-start", "model"], "model"),
        (["--budget", "0"], "budget"),
    ],
)
def test_bad_options_are_one_line_and_write_nothing(
    family: Path, tmp_path: Path, extra: list[str], needle: str
) -> None:
    db, out = tmp_path / "f.sqlite", tmp_path / "t.csv"
    args = ["build-dataset", "--family", str(family), "--db", str(db), "--out", str(out)]
    code, _, err = run_main([*args, *extra])
    assert_one_error_line(code, err, needle)
    assert not db.exists() and not out.exists()


def test_bad_files_are_one_line_and_write_nothing(family: Path, tmp_path: Path) -> None:
    db, out = tmp_path / "f.sqlite", tmp_path / "t.csv"
    broken = tmp_path / "broken.toml"
    broken.write_text("[grid\nr_o = [")
    late = tmp_path / "late.toml"
    late.write_text(TINY.replace("t_end = 5.0", "t_end = 3.0"))  # t_move beyond t_end
    for path, needle in ((tmp_path / "nope.toml", "nope.toml"), (broken, "broken"), (late, "")):
        args = ["build-dataset", "--family", str(path), "--db", str(db), "--out", str(out)]
        code, _, err = run_main(args)
        assert_one_error_line(code, err, needle)
    code, _, err = run_main(
        ["build-dataset", "--family", str(family), "--db", str(db), "--out", str(tmp_path / "t.x")]
    )
    assert_one_error_line(code, err, "--out")
    inside = tmp_path / "inside.toml"  # at phase 0.3 a 0.6 m obstacle contains the start pose
    inside.write_text(TINY.replace("r_o = [0.2]", "r_o = [0.6]").replace("0.4, 0.6", "0.3, 0.6"))
    args = ["build-dataset", "--family", str(inside), "--db", str(db), "--out", str(out)]
    code, _, err = run_main(args)
    assert_one_error_line(code, err, "obstacle_phase = 0.3")
    assert not db.exists() and not out.exists()


def test_an_interrupted_build_resumes_without_losing_or_repeating_a_run(
    family: Path, tmp_path: Path, built
) -> None:
    from cbfsweep.search.build_dataset import BuildProgress, build_family_dataset

    grid = grid_from_file(family)
    searches = family_searches(grid, Scenario(t_move=4.0, t_end=5.0))
    settings = SearchSettings("greedy", budget=BUDGET)

    def stop_after_three(state: BuildProgress) -> None:
        if state.step is not None and state.simulations == 3:
            raise KeyboardInterrupt

    db = tmp_path / "resume.sqlite"
    with Store.create_or_open(db) as store, pytest.raises(KeyboardInterrupt):
        build_family_dataset(
            store, grid, searches, settings, "closed-form", progress=stop_after_three
        )
    with Store.create_or_open(db) as store:
        assert len(store.runs_frame()) == 3  # every finished run was stored
        done = build_family_dataset(store, grid, searches, settings, "closed-form")
        assert len(store.runs_frame()) == done.simulations  # none lost, none twice
    assert done.new_runs == done.simulations - 3
    first, *_ = built
    assert [(a.result.best.k1, a.result.best.k2) for a in done.answers] == [
        (s["k1"], s["k2"]) for s in first["per_search"]
    ]
