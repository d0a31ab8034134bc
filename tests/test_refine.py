"""``predict --refine N``: the local pattern search from a start, on real simulations."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from test_bad_input import assert_one_error_line, run_main
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import Scenario
from cbfsweep.results.score import SEARCH_SWEEP_PREFIX
from cbfsweep.results.store import Store
from cbfsweep.search import Gains, RunRow, SearchSpace
from cbfsweep.search.refine import INITIAL_STEPS, PatternSearch, refine, refine_in_store

runner = CliRunner()

#: A short run of the paper's motion (4 s move, 5 s run): about 0.4 s per simulation.
SHORT = Scenario(t_move=4.0, t_end=5.0)


class Bowl:
    """A synthetic evaluator: collided below κ2 = 4, the score peaks at (30, 5)."""

    def __init__(self) -> None:
        self.calls: list[Gains] = []

    def evaluate(self, r_o: float, gains: Sequence[Gains]) -> list[RunRow]:
        rows = []
        for g in gains:
            self.calls.append(g)
            good = g.k2 >= 4.0
            # tracking worsens fast with κ2, slowly with κ1 (the paper's surface)
            sep = 1.0 + 4.0 * math.log(g.k2 / 5.0) ** 2 + 0.1 * math.log(g.k1 / 30.0) ** 2
            rows.append(
                RunRow(
                    f"{g.k1:g},{g.k2:g}",
                    g.k1,
                    g.k2,
                    "good" if good else "collided",
                    good,
                    1000.0,
                    100.0,
                    sep,
                    fresh=True,
                )
            )
        return rows


def test_pattern_search_climbs_to_the_boundary_within_its_budget() -> None:
    bowl = Bowl()
    result = refine(bowl, 0.2, Gains(10.0, 20.0), 25)
    assert result.simulations <= 25 and len(bowl.calls) == result.simulations
    assert bowl.calls[0] == Gains(10.0, 20.0)  # the start is simulation 1
    assert len({(g.k1, g.k2) for g in bowl.calls}) == len(bowl.calls)  # no repeat
    # κ2 comes down to just above the collision boundary at 4; κ1 barely matters
    assert 4.0 <= result.best.k2 < 6.5
    assert result.best.score >= result.history.scores[0]


def test_pattern_search_polls_k2_finer_than_k1() -> None:
    bowl = Bowl()
    refine(bowl, 0.2, Gains(30.0, 10.0), 5)
    start, *rest = bowl.calls
    ratios = {(round(g.k1 / start.k1, 3), round(g.k2 / start.k2, 3)) for g in rest}
    assert (1.0, 0.8) in ratios  # κ2 down by the factor 1.25 first, around a good run
    assert math.exp(INITIAL_STEPS[0]) > 1.5 * math.exp(INITIAL_STEPS[1]) - 0.5


def test_pattern_search_looks_for_a_good_run_from_a_collided_start() -> None:
    bowl = Bowl()
    result = refine(bowl, 0.2, Gains(30.0, 2.0), 6)
    assert not bowl.calls[0].k2 >= 4.0
    assert result.found_good and result.best.k2 >= 4.0
    assert bowl.calls[1].k2 > 2.0  # collided: κ2 up first


@pytest.mark.parametrize("budget", [1, 2, 7])
def test_pattern_search_stays_in_the_box_and_the_budget(budget: int) -> None:
    bowl = Bowl()
    space = SearchSpace(1.0, 40.0)
    result = refine(bowl, 0.2, Gains(200.0, 0.5), budget, space=space)
    assert result.simulations == len(bowl.calls) <= budget
    assert all(1.0 <= g.k1 <= 40.0 and 1.0 <= g.k2 <= 40.0 for g in bowl.calls)


def test_pattern_search_converges_and_stops_by_itself() -> None:
    bowl = Bowl()
    strategy = PatternSearch(Gains(30.0, 5.0))
    from cbfsweep.search import run_search

    result = run_search(strategy, bowl, 0.2, budget=200)
    assert result.simulations < 200 and strategy.stop_reason is not None
    assert "converged" in strategy.stop_reason


@pytest.fixture(scope="module")
def refined(tmp_path_factory: pytest.TempPathFactory):
    """A real refinement from a collided start at r_o = 0.25 m (the short scenario)."""
    db = tmp_path_factory.mktemp("refine") / "refine.sqlite"
    with Store.create_or_open(db) as store:
        first = refine_in_store(store, SHORT, "closed-form", 0.25, Gains(15.0, 5.0), 5)
    return db, first


def test_refine_is_never_worse_than_its_start_and_respects_n(refined) -> None:
    db, first = refined
    result = first.result
    assert result.simulations <= 5 and result.new_runs == result.simulations
    scores = result.history.scores
    assert result.best.score == pytest.approx(float(np.max(scores)))
    assert result.best.score >= first.start_score
    assert first.start == Gains(15.0, 5.0) and result.history.steps[0].run.status == "collided"
    assert result.found_good  # κ2 up from a collided start finds a safe run
    with Store.open(db, read_only=True) as store:
        sweeps = store.sweeps_frame()
        runs = store.runs_frame()
    assert list(sweeps["grid_name"]) == [f"{SEARCH_SWEEP_PREFIX}refine"]
    assert len(runs) == result.simulations
    best = runs.set_index("run_id").loc[result.best.run_id]
    assert bool(best["good_run"]) and first.best_row["track_sep"] == best["track_sep"]


def test_refine_from_a_good_start_returns_a_good_run_at_least_as_good(tmp_path: Path) -> None:
    with Store.create_or_open(tmp_path / "r.sqlite") as store:
        refinement = refine_in_store(store, SHORT, "closed-form", 0.25, Gains(15.0, 10.0), 3)
    history = refinement.result.history
    assert history.steps[0].run.good_run
    assert refinement.result.found_good
    assert refinement.result.best.score >= refinement.start_score
    start, best = history.steps[0].run, history.steps[history.best_index()].run
    # on the common scale (minima over the refinement's good runs) the answer beats the start
    assert best.track_sep <= start.track_sep or best.ctrl_effort <= start.ctrl_effort


def test_rerunning_a_refinement_spends_no_simulation(refined) -> None:
    db, first = refined
    with Store.create_or_open(db) as store:
        again = refine_in_store(store, SHORT, "closed-form", 0.25, Gains(15.0, 5.0), 5)
        assert len(store.runs_frame()) == first.result.simulations
    assert again.result.new_runs == 0
    assert again.as_dict()["k1"] == first.as_dict()["k1"]
    assert again.as_dict()["k2"] == first.as_dict()["k2"]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("model")
    table = folder / "top1.csv"
    table.write_text("r_o,k1,k2,score,rank\n0.1,70,10,0.98,1\n0.2,15,5,0.98,1\n0.3,15,5,0.97,1\n")
    model = folder / "gains.skops"
    result = runner.invoke(
        app, ["train", "--dataset", str(table), "--out", str(model), "--model", "interp"]
    )
    assert result.exit_code == 0, result.output
    return model


def test_predict_refine_json_adds_simulations(model_file: Path, tmp_path: Path) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text("[scenario]\nt_move = 4.0\nt_end = 5.0\n")
    db = tmp_path / "refine.sqlite"
    args = ["predict", "--model", str(model_file), "--r-o", "0.25", "--scenario", str(scenario)]
    result = runner.invoke(app, [*args, "--simulate", "--refine", "3", "--db", str(db), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert {"k1", "k2", "good_run", "ctrl_effort", "track_sep", "simulations"} <= set(payload)
    assert 1 <= payload["simulations"] <= 3
    assert (payload["start_k1"], payload["start_k2"]) == (payload["raw_k1"], payload["raw_k2"])
    with Store.open(db, read_only=True) as store:
        runs = store.runs_frame().set_index("run_id")
    assert len(runs) == payload["simulations"]
    assert runs.loc[payload["run_id"], "track_sep"] == pytest.approx(payload["track_sep"])
    assert payload["score"] >= payload["start_score"]


@pytest.mark.parametrize("refine_arg", ["0", "-3"])
def test_predict_refine_bad_budget_is_one_line(
    model_file: Path, tmp_path: Path, refine_arg: str
) -> None:
    db = tmp_path / "refine.sqlite"
    args = ["predict", "--model", str(model_file), "--r-o", "0.25", "--refine", refine_arg]
    code, _, err = run_main([*args, "--db", str(db)])
    assert_one_error_line(code, err, "--refine")
    assert not db.exists()
