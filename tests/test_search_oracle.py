"""Oracle mode on a fixture database written through the Store, and real searches sharing run
ids with the grid."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from cbfsweep.core.config import RunSpec, Scenario, run_id
from cbfsweep.core.metrics import TRAJECTORY_COLUMNS, Metrics
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.grids import Grid
from cbfsweep.pipeline.sweep import run_sweep, start_sweep
from cbfsweep.results.store import RunRecord, Store
from cbfsweep.search import Gains, make_strategy, run_search
from cbfsweep.search.compare import (
    BenchmarkSettings,
    benchmark,
    measure,
    summarise,
    tune_greedy,
)
from cbfsweep.search.evaluate import SimulationEvaluator
from cbfsweep.search.greedy import GreedyParams
from cbfsweep.search.oracle import GridOracle

GAINS = (1.0, 3.0, 5.0, 10.0)
RADII = (0.2, 0.3)


def quality(r_o: float, k1: float, k2: float) -> float:
    """Synthetic quality: collides below k2 = 3, best near (5, 3) at 0.2 m, (10, 5) at 0.3 m."""
    if k2 < 3:
        return 0.0
    centre = (5.0, 3.0) if r_o == 0.2 else (10.0, 5.0)
    return float(np.exp(-((np.log(k1 / centre[0])) ** 2 + (np.log(k2 / centre[1])) ** 2)))


def record(scenario: Scenario, key: str, spec: RunSpec, solver: str = "closed-form") -> RunRecord:
    q = quality(spec.r_o, spec.k1, spec.k2)
    good = q > 0
    metrics = Metrics(
        min_clearance=0.1 if good else -0.01,
        collided=not good,
        min_h=0.01,
        end_error=0.001,
        reached=True,
        finite=True,
        good_run=good,
        ctrl_effort=1000.0 / q if good else 900.0,
        ctrl_effort_dyn=100.0 / q if good else 90.0,
        track_sep=1.0 / q if good else 0.5,
        qp_active_fraction=0.1,
        qp_failures=0,
        qp_first_failure_t=float("nan"),
        max_velocity_ratio=1.0,
        max_effort_ratio=0.5,
        steps=12000,
        wall_time_s=0.3,
    )
    return RunRecord(
        run_id(scenario, spec, solver),
        key,
        solver,
        spec,
        "good" if good else "collided",
        None,
        metrics,
        np.zeros((2, len(TRAJECTORY_COLUMNS))),
    )


def write_sweep(store: Store, name: str, specs: list[RunSpec], scenario: Scenario) -> None:
    key = store.add_scenario(scenario)
    sweep_id = start_sweep(
        store,
        name=name,
        grid_json=name,
        scenario=scenario,
        solver="closed-form",
        n_runs=len(specs),
    )
    store.write_results([record(scenario, key, spec) for spec in specs], sweep_id)
    store.finish_sweep(sweep_id)


@pytest.fixture(scope="module")
def fixture_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("oracle") / "grid.sqlite"
    scenario = Scenario()
    with Store.create_or_open(path) as store:
        grid = [RunSpec(r, k1, k2) for r in RADII for k1, k2 in itertools.product(GAINS, GAINS)]
        write_sweep(store, "fixture", grid, scenario)
        # an off-grid run that only a search stored: the oracle must not answer with it
        write_sweep(store, "search:greedy", [RunSpec(0.2, 6.0, 3.0)], scenario)
    return path


@pytest.fixture(scope="module")
def oracle(fixture_db: Path) -> GridOracle:
    with Store.open(fixture_db) as store:
        return GridOracle.from_store(store)


def test_oracle_reads_the_grid_of_the_database(oracle: GridOracle) -> None:
    assert oracle.radii == RADII
    points = oracle.grid_points(0.2)
    assert len(points) == 16
    assert sorted(set(points["k1"])) == list(GAINS)  # the search's (6, 3) is left out


def test_oracle_answers_the_nearest_grid_point_in_log_kappa(oracle: GridOracle) -> None:
    # 7.2 is nearer 5 on a linear scale but nearer 10 on a log scale (ln 7.2 − ln 5 = 0.365,
    # ln 10 − ln 7.2 = 0.329)
    _, snapped = oracle.locate(0.2, Gains(7.2, 3.0))
    assert (snapped.k1, snapped.k2) == (10.0, 3.0)
    _, snapped = oracle.locate(0.2, Gains(7.0, 2.0))
    assert (snapped.k1, snapped.k2) == (5.0, 3.0)
    row = oracle.evaluate(0.2, [Gains(7.2, 3.0)])[0]
    assert row.run_id == run_id(Scenario(), RunSpec(0.2, 10.0, 3.0), "closed-form")
    assert row.good_run and row.status == "good" and not row.fresh


def test_oracle_refuses_a_radius_the_sweep_lacks(oracle: GridOracle) -> None:
    with pytest.raises(ConfigError, match=r"0\.25.*0\.2, 0\.3"):
        oracle.evaluate(0.25, [Gains(1.0, 1.0)])


def test_oracle_refuses_mixed_scenarios(tmp_path: Path) -> None:
    path = tmp_path / "two.sqlite"
    with Store.create_or_open(path) as store:
        write_sweep(store, "a", [RunSpec(0.2, 1.0, 3.0)], Scenario())
        write_sweep(store, "b", [RunSpec(0.2, 1.0, 3.0)], Scenario(kp=90.0))
        with pytest.raises(ConfigError, match="scenario_hash"):
            GridOracle.from_store(store)
        chosen = GridOracle.from_store(store, scenario_hash=store.add_scenario(Scenario()))
        assert len(chosen.grid_points(0.2)) == 1


def test_grid_scores_are_normalised_over_all_grid_runs(oracle: GridOracle) -> None:
    scores = oracle.grid_scores(0.2)
    points = oracle.grid_points(0.2)
    best = points.loc[scores.to_numpy().argmax()]
    assert (best["k1"], best["k2"]) == (5.0, 3.0)
    assert scores.max() == pytest.approx(1.0)  # (5, 3) has the least effort and separation
    assert (scores[~points["good_run"].to_numpy()] == 0).all()


def test_benchmark_measures_regret_on_the_grid_scale(oracle: GridOracle) -> None:
    trials = benchmark(
        oracle, BenchmarkSettings(strategies=("greedy", "random"), seeds=2, budget=8)
    )
    assert {(t.strategy, t.seed) for t in trials} == {("greedy", 0), ("random", 0), ("random", 1)}
    for t in trials:
        assert 0.0 <= t.regret <= 1.0
        assert len(t.curve) == t.simulations
        assert t.regret == pytest.approx(1.0 - t.curve[-1])
        if t.to_5pct is not None:
            assert t.curve[t.to_5pct - 1] >= 0.95
            assert all(c < 0.95 for c in t.curve[: t.to_5pct - 1])
    summary = summarise(trials)
    assert set(summary["strategy"]) == {"greedy", "random"}
    assert (summary.loc[summary["strategy"] == "random", "seeds"] == 2).all()


def test_measure_scores_the_answer_on_the_grid(oracle: GridOracle) -> None:
    result = run_search(make_strategy("greedy", params=GreedyParams(gamma=2.0)), oracle, 0.3)
    trial = measure(result, oracle.grid_scores(0.3))
    grid = oracle.grid_scores(0.3)
    assert trial.grid_best == pytest.approx(grid.max())
    assert trial.grid_score == pytest.approx(grid[result.best.run_id])


def test_search_runs_share_run_ids_with_the_grid_both_ways(tmp_path: Path) -> None:
    """A real search stores ordinary runs: a grid reuses them, and a later search reuses the
    grid's. γ = 9 makes greedy propose (1, 1), (1, 10), (10, 1), (10, 10), a 2 × 2 grid."""
    scenario = Scenario()
    path = tmp_path / "shared.sqlite"
    with Store.create_or_open(path) as store:
        evaluator = SimulationEvaluator(store, scenario, strategy="greedy")
        result = run_search(
            make_strategy("greedy", params=GreedyParams(gamma=9.0)), evaluator, 0.1, budget=4
        )
        evaluator.close()
        proposed = [(s.proposal.k1, s.proposal.k2) for s in result.history.steps]
        assert proposed == [(1.0, 1.0), (1.0, 10.0), (10.0, 1.0), (10.0, 10.0)]
        assert result.new_runs == 4
        expected = {run_id(scenario, RunSpec(0.1, k1, k2), "closed-form") for k1, k2 in proposed}
        assert result.history.run_ids == expected
        summary = run_sweep(store, Grid("mini", (0.1,), (1.0, 10.0), (1.0, 10.0)), scenario)
        assert (summary.reused, summary.simulated) == (4, 0)
        again = SimulationEvaluator(store, scenario, strategy="greedy")
        repeat = run_search(
            make_strategy("greedy", params=GreedyParams(gamma=9.0)), again, 0.1, budget=4
        )
        again.close()
        assert repeat.new_runs == 0
        assert repeat.best == result.best
        stored = store.runs_frame(r_o=0.1)
        assert set(stored["run_id"]) == expected
        sweeps = store.sweeps_frame()
        assert {"search:greedy", "mini"} <= set(sweeps["grid_name"])
        # the grid sweep answers the oracle; the search sweeps alone would not
        oracle = GridOracle.from_store(store)
        assert len(oracle.grid_points(0.1)) == 4


def test_tune_greedy_ranks_settings_and_holds_radii_out(oracle: GridOracle) -> None:
    summary, held_out = tune_greedy(oracle, gammas=(2.0, 5.0), i_values=(1,), j_values=(1, 2))
    assert len(summary) == 4
    assert list(summary.columns[:4]) == ["gamma", "i", "j", "passed"]
    assert summary["passed"].is_monotonic_decreasing
    assert list(held_out["r_o"]) == list(RADII)
    assert held_out["gamma"].isin([2.0, 5.0]).all()
