"""One owner per rule: a good run, a grid run and the ranking, in Python and SQL alike.

``cbfsweep.results.score`` states each rule once in Python (``good_mask``, ``grid_run_ids``,
``rank_runs``) and once in SQL (``sql/queries/ranked_runs.sql``, read by ``judged_runs``);
these tests hold the twins equal on real databases, and check that every consumer (dataset,
the report's Table 1, the oracle, a search's incumbent) ranks by the stored score.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from model_db import FakeRun, _metrics, build_db
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.pipeline.dataset import top_k
from cbfsweep.render.report import training_table
from cbfsweep.results.score import (
    HELD_OUT_SWEEP_PREFIX,
    SEARCH_SWEEP_PREFIX,
    best_first,
    good_mask,
    grid_gain_range,
    grid_run_ids,
    judged_runs,
    rank_runs,
    ranked_runs,
    write_scores,
)
from cbfsweep.results.store import Store
from cbfsweep.search.oracle import GridOracle

# every outcome at two radii, ties in score (equal metrics) broken by κ1 then κ2
GRID = [
    FakeRun(0.1, 10, 10, "good", ctrl_effort=100.0, ctrl_effort_dyn=40.0, track_sep=2.0),
    FakeRun(0.1, 20, 10, "good", ctrl_effort=200.0, ctrl_effort_dyn=10.0, track_sep=1.0),
    FakeRun(0.1, 20, 20, "good", ctrl_effort=200.0, ctrl_effort_dyn=10.0, track_sep=1.0),
    FakeRun(0.1, 5, 20, "good", ctrl_effort=200.0, ctrl_effort_dyn=10.0, track_sep=1.0),
    FakeRun(0.1, 1, 1, "collided", ctrl_effort=50.0, ctrl_effort_dyn=5.0, track_sep=0.1),
    FakeRun(0.1, 2, 2, "diverged", ctrl_effort=50.0, ctrl_effort_dyn=5.0, track_sep=0.1),
    FakeRun(0.1, 3, 3, "failed"),
    FakeRun(0.2, 10, 10, "good", ctrl_effort=300.0, ctrl_effort_dyn=30.0, track_sep=3.0),
    FakeRun(0.2, 30, 30, "good", ctrl_effort=250.0, ctrl_effort_dyn=60.0, track_sep=2.0),
    FakeRun(0.2, 10, 100, "stalled", ctrl_effort=30.0, ctrl_effort_dyn=3.0, track_sep=0.3),
]
# a search added off-grid gains (one of them the best of its radius), and reused a grid run
SEARCH = [
    FakeRun(0.1, 12, 12, "good", ctrl_effort=10.0, ctrl_effort_dyn=1.0, track_sep=0.1),
    FakeRun(0.2, 0.5, 150, "good", ctrl_effort=10.0, ctrl_effort_dyn=1.0, track_sep=0.1),
    GRID[0],
]
# validation added held-out radii
HELD_OUT = [
    FakeRun(0.15, 15, 15, "good", ctrl_effort=10.0, ctrl_effort_dyn=1.0, track_sep=0.1),
    FakeRun(0.15, 300, 300, "collided"),
]


def _name_last_sweep(path: Path, name: str) -> None:
    with Store.open(path) as store, store.connection as connection:
        connection.execute(
            "UPDATE sweeps SET grid_name = ? WHERE id = (SELECT max(id) FROM sweeps)", (name,)
        )


@pytest.fixture()
def mixed_db(tmp_path: Path) -> Path:
    path = build_db(tmp_path / "mixed.sqlite", GRID)
    build_db(path, SEARCH)
    _name_last_sweep(path, f"{SEARCH_SWEEP_PREFIX}greedy")
    build_db(path, HELD_OUT)
    _name_last_sweep(path, f"{HELD_OUT_SWEEP_PREFIX}mlp")
    with Store.open(path) as store:
        write_scores(store, effort="ctrl_effort_dyn")
    return path


def _gains(frame: pd.DataFrame) -> set[tuple[float, float, float]]:
    return {(float(r), float(a), float(b)) for r, a, b in frame[["r_o", "k1", "k2"]].to_numpy()}


def test_good_run_of_a_stored_run_is_the_simulators(mixed_db: Path) -> None:
    with Store.open(mixed_db) as store:
        runs = store.runs_frame()
        judged = judged_runs(store).set_index("run_id")
    python = good_mask(runs).set_axis(runs["run_id"])
    assert set(runs["status"]) == {"good", "collided", "stalled", "diverged", "failed"}
    assert judged["good_run"].loc[python.index].tolist() == python.tolist()
    assert python.sum() == 9 and runs.loc[python.to_numpy(), "status"].eq("good").all()
    for collided, reached, finite in itertools.product((False, True), repeat=3):
        metrics = dataclasses.replace(
            _metrics(GRID[0]),
            collided=collided,
            reached=reached,
            finite=finite,
            good_run=finite and reached and not collided,
        )
        frame = pd.DataFrame({"status": [metrics.outcome], "good_run": [metrics.good_run]})
        assert bool(good_mask(frame).iloc[0]) == metrics.good_run


def test_grid_runs_leave_out_what_a_search_or_validation_added(mixed_db: Path) -> None:
    with Store.open(mixed_db) as store:
        python = grid_run_ids(store)
        judged = judged_runs(store)
        gain_range = grid_gain_range(store)
        table = top_k(store, k=10)
        oracle = GridOracle.from_store(store)
    sql = frozenset(judged.loc[judged["grid_run"], "run_id"])
    assert python == sql and len(sql) == len(GRID)  # the reused grid run stays a grid run
    assert _gains(judged[judged["grid_run"]]) == {(r.r_o, r.k1, r.k2) for r in GRID}
    assert gain_range == (1.0, 100.0)  # not 0.5 or 300 (search, validation)
    assert _gains(table) <= {(r.r_o, r.k1, r.k2) for r in GRID}
    assert 0.15 not in set(table["r_o"]) and oracle.radii == (0.1, 0.2)


def test_sql_ranking_is_the_python_ranking(mixed_db: Path) -> None:
    with Store.open(mixed_db) as store:
        every = judged_runs(store)
        sql = ranked_runs(store)
    python = rank_runs(every[every["grid_run"]])
    columns = ["scenario_hash", "r_o", "k1", "k2", "run_id", "rank"]
    assert sql[columns].values.tolist() == python[columns].values.tolist()
    at_01 = sql[sql["r_o"] == 0.1][["k1", "k2"]].values.tolist()
    assert at_01 == [[5, 20], [20, 10], [20, 20], [10, 10]]  # equal scores: κ1, then κ2


def test_best_first_breaks_ties_by_k1_k2_then_run_id() -> None:
    order = best_first([0.5, 0.9, 0.9, 0.9, 0.9], [1, 2, 1, 1, 1], [1, 1, 2, 2, 1], list("abdcz"))
    assert order.tolist() == [4, 3, 2, 1, 0]


def test_every_consumer_ranks_by_the_stored_score(tmp_path: Path) -> None:
    """After `score --effort ctrl_effort_dyn`: dataset, Table 1, oracle and search agree."""
    db = build_db(tmp_path / "grid.sqlite", GRID)
    runner = CliRunner()
    result = runner.invoke(app, ["score", "--db", str(db), "--effort", "ctrl_effort_dyn"])
    assert result.exit_code == 0, result.output
    with Store.open(db) as store:
        best = ranked_runs(store, rank_max=1).set_index("r_o")
        table = top_k(store, k=3)
        key = str(best["scenario_hash"].iloc[0])
        report_table, _ = training_table(store, key, 3)
        oracle = GridOracle.from_store(store)
    pd.testing.assert_frame_equal(report_table, table)
    first = table[table["rank"] == 1].set_index("r_o")
    for r_o in oracle.radii:
        stored_best = (best.loc[r_o, "k1"], best.loc[r_o, "k2"])
        assert (first.loc[r_o, "k1"], first.loc[r_o, "k2"]) == stored_best
        grid = oracle.grid_scores(r_o, "ctrl_effort_dyn")
        points = oracle.grid_points(r_o).set_index("run_id")
        top = grid[grid == grid.max()].index
        ranked = points.loc[top].assign(score=grid.loc[top]).reset_index()
        winner = ranked.iloc[
            best_first(ranked["score"], ranked["k1"], ranked["k2"], ranked["run_id"])[0]
        ]
        assert (winner["k1"], winner["k2"]) == stored_best
        assert np.isclose(grid.max(), best.loc[r_o, "score"])
        args = [
            "search",
            "--db",
            str(db),
            "--oracle",
            "--r-o",
            str(r_o),
            "--json",
            "--strategy",
            "random",
            "--budget",
            "7",
            "--effort",
            "ctrl_effort_dyn",
        ]
        found = runner.invoke(app, args)
        assert found.exit_code in (0, 1), found.output
        payload = json.loads(found.output)
        assert np.isclose(payload["grid_best"], best.loc[r_o, "score"])
    args = ["compare-search", "--db", str(db), "--json", "--strategies", "greedy", "--seeds", "1"]
    args += ["--effort", "ctrl_effort_dyn", "--out-dir", str(tmp_path)]
    compared = runner.invoke(app, args)
    assert compared.exit_code == 0, compared.output
    for row in json.loads(compared.output)["grid"]:
        r_o = row["r_o"]
        assert (row["best_k1"], row["best_k2"]) == (best.loc[r_o, "k1"], best.loc[r_o, "k2"])
        assert np.isclose(row["grid_best"], best.loc[r_o, "score"])
