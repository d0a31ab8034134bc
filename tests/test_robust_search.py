"""``cbfsweep search --robust`` and ``build-dataset --robust``: searches by the robust score.

Each proposal runs in the nominal plant and on the same N sampled plants; the answer must be
the robust-best pair of :mod:`cbfsweep.results.robust` over the runs the search stored.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from test_bad_input import assert_one_error_line, run_main
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import Scenario, scenario_hash
from cbfsweep.core.uncertainty import uncertainty_from_table
from cbfsweep.pipeline.dataset import read_dataset
from cbfsweep.pipeline.table_score import table_score
from cbfsweep.results.robust import RobustSettings, best_pairs, robust_table
from cbfsweep.results.score import judged_runs
from cbfsweep.results.store import Store

runner = CliRunner()

BOX = {"payload_mass": [0.0, 3.0], "link_mass_scale": [0.9, 1.1]}
SCENARIO_TOML = """
[scenario]
t_move = 5.0
t_end = 6.0

[uncertainty]
payload_mass = [0.0, 3.0]
link_mass_scale = [0.9, 1.1]
"""
FAMILY_TOML = """
[grid]
name = "fam"
r_o = [0.2]
k1 = [5, 20, 60]
k2 = [5, 20]

[grid.scenario]
obstacle_phase = [0.4, 0.5]

[scenario]
t_move = 5.0
t_end = 6.0

[uncertainty]
payload_mass = [0.0, 3.0]
"""
#: A robust search of 4 gain pairs on 2 sampled plants of seed 3 (12 runs).
SEARCH = ["--r-o", "0.2", "--strategy", "random", "--budget", "4", "--robust", "--samples", "2"]


def _search(tmp_path: Path, *extra: str) -> dict:
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(SCENARIO_TOML)
    args = ["search", "--db", str(tmp_path / "r.sqlite"), "--scenario", str(scenario), *SEARCH]
    result = runner.invoke(app, [*args, "--seed", "3", *extra, "--json"])
    assert result.exit_code in (0, 1), result.output
    return json.loads(result.stdout)


@pytest.mark.slow  # simulates: a search in real mode
def test_the_robust_search_answers_the_robust_best_pair_of_its_stored_runs(tmp_path: Path):
    payload = _search(tmp_path)
    assert payload["score_kind"] == "robust" and (payload["samples"], payload["seed"]) == (2, 3)
    assert payload["pairs"] == 4 and payload["simulations"] == 4 * 3 == payload["new_runs"]
    with Store.open(tmp_path / "r.sqlite", read_only=True) as store:
        table = robust_table(store, RobustSettings())
        runs = store.with_samples(store.runs_frame())
        # the nominal ranking sees only the nominal scenario; its runs are a search's, not
        # grid runs, and the sampled plants' runs are none of its
        assert store.query("scenario_hashes", {})["scenario_hash"].tolist() == [
            scenario_hash(Scenario(t_move=5.0, t_end=6.0))
        ]
        nominal = judged_runs(store, scenario_hash=table["scenario_hash"].iloc[0])
    assert len(runs) == 12 and len(table) == 4 and (table["samples"] == 2).all()
    assert not nominal["grid_run"].any() and len(nominal) == 4
    best = best_pairs(table, pd.DataFrame(columns=["scenario_hash", "r_o", "k1", "k2"]))
    assert payload["found_good"] and 0 < table["robust_good"].sum() < 4  # a real choice
    assert (payload["k1"], payload["k2"]) == (best["robust_k1"][0], best["robust_k2"][0])
    assert payload["score"] == pytest.approx(best["robust_score"][0], rel=1e-12)
    # common random numbers: sample i is the same plant, the draw (3, i), for every pair
    sampled = runs[runs["sample"].notna()]
    box = uncertainty_from_table(BOX)
    for index, part in sampled.groupby("sample"):
        plants = {json.dumps(p, sort_keys=True) for p in part["plant"]}
        assert len(part) == 4 and len(plants) == 1
        plant = json.loads(plants.pop())
        assert plant["payload_mass"] == box.sample(3, int(index))["payload_mass"]
        assert plant["link_mass_scale"] == box.sample(3, int(index))["link_mass_scale"]
    # score --robust over the same database agrees
    scored = runner.invoke(app, ["score", "--db", str(tmp_path / "r.sqlite"), "--robust"])
    assert scored.exit_code == 0, scored.output
    # a rerun reuses every stored run and answers the same
    again = _search(tmp_path)
    assert again["new_runs"] == 0 and (again["k1"], again["k2"]) == (payload["k1"], payload["k2"])
    with Store.open(tmp_path / "r.sqlite", read_only=True) as store:
        assert len(store.runs_frame()) == 12


@pytest.mark.slow  # simulates: a search in real mode
def test_the_paper_search_says_its_score(tmp_path: Path):
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(SCENARIO_TOML)
    args = ["search", "--db", str(tmp_path / "p.sqlite"), "--scenario", str(scenario)]
    result = runner.invoke(
        app, [*args, "--r-o", "0.2", "--strategy", "random", "--budget", "2", "--json"]
    )
    assert result.exit_code in (0, 1), result.output
    payload = json.loads(result.stdout)
    assert payload["score_kind"] == "paper" and payload["simulations"] == 2
    assert "samples" not in payload


def test_build_dataset_robust_ranks_each_point_by_the_robust_score(tmp_path: Path):
    family = tmp_path / "fam.toml"
    family.write_text(FAMILY_TOML)
    out = tmp_path / "table.csv"
    args = ["build-dataset", "--family", str(family), "--db", str(tmp_path / "b.sqlite")]
    args += ["--out", str(out), "--strategy", "random", "--budget", "2", "--warm-start", "none"]
    args += ["--robust", "--samples", "2", "--seed", "1", "--json"]
    result = runner.invoke(app, args)
    assert result.exit_code in (0, 1), result.output
    payload = json.loads(result.stdout)
    assert payload["score"] == "robust" and (payload["samples"], payload["seed"]) == (2, 1)
    assert payload["simulations"] == 2 * 2 * 3 == payload["new_runs"]
    assert payload["grid_runs"] == 2 * 6 * 3
    with Store.open(tmp_path / "b.sqlite", read_only=True) as store:
        table = robust_table(store, RobustSettings())
    assert len(table) == 4 and table["scenario_hash"].nunique() == 2
    best = best_pairs(table, pd.DataFrame(columns=["scenario_hash", "r_o", "k1", "k2"]))
    assert any(row["found_good"] for row in payload["per_search"])
    for row in payload["per_search"]:
        mine = best[best["scenario_hash"] == row["scenario_hash"]]
        if row["found_good"]:
            assert (row["k1"], row["k2"]) == (mine["robust_k1"].iloc[0], mine["robust_k2"].iloc[0])
    assert payload["out"] is not None  # a point found a robust-good pair
    written = read_dataset(out)
    assert len(written) == payload["rows"] and table_score(pd.read_csv(out)) == "robust"
    again = json.loads(runner.invoke(app, args).stdout)
    assert again["new_runs"] == 0


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (["--samples", "2"], ["--samples", "--robust"]),
        (["--alpha", "0.1"], ["--alpha", "--robust"]),
        (["--robust"], ["--robust needs --samples"]),
        (["--robust", "--samples", "2", "--oracle"], ["--oracle"]),
        (["--robust", "--samples", "0"], ["--samples"]),
    ],
)
def test_bad_robust_options_are_one_line_and_exit_2(tmp_path: Path, extra, needles):
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(SCENARIO_TOML)
    db = tmp_path / "x.sqlite"
    args = ["search", "--db", str(db), "--r-o", "0.2", "--scenario", str(scenario), *extra]
    code, _, err = run_main(args)
    assert_one_error_line(code, err, *needles)
    assert not db.exists()


def test_a_robust_search_needs_an_uncertainty_table(tmp_path: Path):
    db = tmp_path / "x.sqlite"
    code, _, err = run_main(
        ["search", "--db", str(db), "--r-o", "0.2", "--robust", "--samples", "2"]
    )
    assert_one_error_line(code, err, "[uncertainty]", "--uncertainty")
    assert not db.exists()
