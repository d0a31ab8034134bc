"""The uncertainty table, its samples, and the falsifier (``cbfsweep falsify``).

The falsifier must find the collision an unknown payload causes (it is there: 0.5 kg make the
paper's (15, 5) at r_o = 0.2 m collide, tests/test_plant.py), reproduce its proposals from
its seed, resume from the database without simulating, and write a worst case that
``cbfsweep simulate --scenario`` replays bit for bit.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario, load_scenario
from cbfsweep.core.uncertainty import Distribution, uncertainty_from_table
from cbfsweep.exceptions import ConfigError
from cbfsweep.results.store import Store
from cbfsweep.search.falsify import FalsifySettings, falsify

runner = CliRunner()

#: The paper's motion in 6 s: the obstacle at mid-path, each run a quarter of a paper run.
SHORT = Scenario(t_move=5.0, t_end=6.0)


def test_the_table_reads_ranges_and_truncated_normals():
    box = uncertainty_from_table(
        {
            "link_mass_scale": [0.9, 1.1],
            "payload_mass": {"mean": 1, "std": 0.5, "low": 0, "high": 3},
        }
    )
    assert box.keys == ("payload_mass", "link_mass_scale")  # the order of PLANT_KEYS
    assert box.as_dict()["link_mass_scale"] == [0.9, 1.1]
    draws = [box.sample(7, i) for i in range(400)]
    masses = np.array([d["payload_mass"] for d in draws])
    scales = np.array([d["link_mass_scale"] for d in draws])
    assert masses.min() >= 0.0 and masses.max() <= 3.0 and abs(masses.mean() - 1.0) < 0.1
    assert scales.min() >= 0.9 and scales.max() <= 1.1 and abs(scales.mean() - 1.0) < 0.01
    # common random numbers: sample i of a seed is the same plant, drawn alone or with others
    assert box.sample(7, 123) == draws[123] and box.sample(8, 123) != draws[123]
    case = box.scenario(SHORT, draws[0])
    assert case.plant.payload_mass == draws[0]["payload_mass"] and case.t_end == SHORT.t_end


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({}, "must be a table with at least one key"),
        ({"payload": [0, 1]}, "unknown uncertainty key(s) payload; available: payload_mass"),
        ({"payload_mass": [1.0]}, "must be [low, high]"),
        ({"payload_mass": [2.0, 1.0]}, "low (2.0) must be <= high (1.0)"),
        ({"payload_mass": [-1.0, 1.0]}, "payload_mass must be finite and >= 0"),
        ({"link_mass_scale": [0.0, 1.0]}, "link_mass_scale must be > 0"),
        ({"payload_mass": {"mean": 1.0, "low": 0, "high": 2}}, "missing: std"),
        ({"payload_mass": {"mean": 1, "std": 0, "low": 0, "high": 2}}, "std must be > 0"),
        ({"payload_mass": [0.0, math.inf]}, "high must be finite"),
    ],
)
def test_bad_tables_are_refused_in_one_line(table: dict, message: str):
    with pytest.raises(ConfigError, match=re.escape(message)):
        uncertainty_from_table(table)


def test_a_truncated_normal_is_its_inverse_cdf_and_stays_in_its_interval():
    from statistics import NormalDist

    far = Distribution(0.0, 1.0, mean=50.0, std=0.1)  # its mass is far outside: the bound
    assert far.value(0.5) == 1.0
    tail = Distribution(0.0, 1.0, mean=-0.5, std=0.1)  # in the tail, not clipped to one value
    values = [tail.value(u) for u in np.linspace(0.0, 0.999, 50)]
    assert values == sorted(values) and values[0] < 1e-9 and values[-1] > 0.05
    wide = Distribution(0.0, 1.0, mean=0.5, std=2.0)
    assert all(0.0 <= wide.value(u) <= 1.0 for u in np.linspace(0, 0.999, 200))
    # the median of a normal truncated symmetrically is its mean
    assert Distribution(-1.0, 3.0, mean=1.0, std=0.7).value(0.5) == pytest.approx(1.0, abs=1e-12)
    normal = NormalDist(1.0, 0.7)
    u = (normal.cdf(1.2) - normal.cdf(-1.0)) / (normal.cdf(3.0) - normal.cdf(-1.0))
    assert Distribution(-1.0, 3.0, mean=1.0, std=0.7).value(u) == pytest.approx(1.2, abs=1e-9)


def test_a_key_keeps_its_samples_when_another_key_changes():
    one = uncertainty_from_table({"payload_mass": [0.0, 3.0], "link_mass_scale": [0.9, 1.1]})
    other = uncertainty_from_table({"payload_mass": [0.0, 1.0], "link_mass_scale": [0.9, 1.1]})
    alone = uncertainty_from_table({"link_mass_scale": [0.9, 1.1]})
    for i in range(50):
        scale = one.sample(3, i)["link_mass_scale"]
        assert (
            other.sample(3, i)["link_mass_scale"] == scale == alone.sample(3, i)["link_mass_scale"]
        )


BOX = uncertainty_from_table({"payload_mass": [0.0, 3.0], "link_mass_scale": [0.9, 1.1]})


@pytest.mark.slow
def test_the_falsifier_finds_the_payload_collision_and_resumes(tmp_path: Path):
    """(15, 5) at r_o = 0.2 m clears the obstacle on the model and collides with an unknown
    payload: the falsifier finds a colliding plant; a second call with the same seed proposes
    the same plants and simulates nothing; another seed proposes others."""
    spec = RunSpec(0.2, 15.0, 5.0)
    db = tmp_path / "f.sqlite"
    with Store.create_or_open(db) as store:
        first = falsify(store, SHORT, spec, BOX, FalsifySettings(12, seed=3, strategy="tpe"))
        again = falsify(store, SHORT, spec, BOX, FalsifySettings(12, seed=3, strategy="tpe"))
        other = falsify(store, SHORT, spec, BOX, FalsifySettings(4, seed=4, strategy="tpe"))
        nominal = store.runs_by_id([first.trials[0].run_id])
    assert first.collided and first.worst.collided and first.worst.clearance < 0.0
    assert 1 <= first.collisions <= 12 and 1 <= (first.first_collision or 0) <= 12
    assert first.least_clearance == first.worst.clearance
    assert first.simulations == first.new_runs == 12 and len(first.trials) == 12
    assert [t.values for t in again.trials] == [t.values for t in first.trials]
    assert again.new_runs == 0 and again.worst == first.worst
    assert other.trials[0].values != first.trials[0].values
    assert nominal and first.scenario.plant.payload_mass == first.worst.values["payload_mass"]
    # the worst plant carries a real payload: the model itself keeps (15, 5) clear
    assert first.worst.values["payload_mass"] > 0.3


@pytest.mark.slow
def test_falsify_writes_a_worst_case_that_simulate_replays(tmp_path: Path):
    scenario = tmp_path / "short.toml"
    scenario.write_text("[scenario]\nt_move = 5.0\nt_end = 6.0\n")
    box = tmp_path / "box.toml"
    box.write_text("[uncertainty]\npayload_mass = [0.0, 3.0]\nlink_mass_scale = [0.9, 1.1]\n")
    out = tmp_path / "worst.toml"
    args = ["--r-o", "0.2", "--k1", "15", "--k2", "5", "--scenario", str(scenario)]
    result = runner.invoke(
        app,
        ["falsify", *args, "--uncertainty", str(box), "--db", str(tmp_path / "f.sqlite"),
         "--budget", "6", "--strategy", "random", "--out", str(out), "--json"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["simulations"] == 6 and payload["scenario_file"] == str(out)
    assert set(payload["plant"]) == {"payload_mass", "link_mass_scale"}
    worst = load_scenario(out)
    assert worst.plant.payload_mass == payload["uncertain"]["payload_mass"]
    replay = runner.invoke(
        app,
        ["simulate", "--r-o", "0.2", "--k1", "15", "--k2", "5", "--scenario", str(out), "--json"],
    )
    assert replay.exit_code == 0, replay.output
    run = json.loads(replay.stdout)
    assert run["run_id"] == payload["run_id"]
    assert run["min_clearance"] == payload["worst_min_clearance"]  # bit for bit


def test_falsify_refuses_bad_input_before_writing(tmp_path: Path):
    box = tmp_path / "box.toml"
    box.write_text("[uncertainty]\npayload = [0.0, 3.0]\n")
    db = tmp_path / "f.sqlite"
    result = runner.invoke(
        app,
        ["falsify", "--r-o", "0.2", "--k1", "15", "--k2", "5", "--uncertainty", str(box),
         "--db", str(db), "--budget", "3"],
    )  # fmt: skip
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown uncertainty key(s) payload" in lines[0]
    box.write_text("[uncertainty]\npayload_mass = [0.0, 3.0]\n")
    result = runner.invoke(
        app,
        ["falsify", "--r-o", "0.2", "--k1", "15", "--k2", "5", "--uncertainty", str(box),
         "--db", str(db), "--strategy", "grid"],
    )  # fmt: skip
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        "cbfsweep: error: unknown --strategy 'grid'; available: cmaes, tpe, random"
    )
    assert not db.exists()


def test_falsify_takes_the_gains_a_model_predicts(tmp_path: Path):
    table = tmp_path / "table.csv"
    table.write_text("r_o,k1,k2,score,rank\n0.1,10,5,1.0,1\n0.2,20,7,1.0,1\n0.3,40,9,1.0,1\n")
    model = tmp_path / "gains.skops"
    trained = runner.invoke(
        app, ["train", "--dataset", str(table), "--model", "interp", "--out", str(model)]
    )
    assert trained.exit_code == 0, trained.output
    predicted = json.loads(
        runner.invoke(app, ["predict", "--model", str(model), "--r-o", "0.15", "--json"]).stdout
    )
    box = tmp_path / "box.toml"
    box.write_text("[uncertainty]\npayload_mass = [0.0, 1.0]\n")
    db = tmp_path / "f.sqlite"
    common = ["falsify", "--r-o", "0.15", "--uncertainty", str(box), "--db", str(db)]
    result = runner.invoke(
        app, [*common, "--model", str(model), "--budget", "2", "--strategy", "random", "--json"]
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert (payload["k1"], payload["k2"]) == (predicted["k1"], predicted["k2"])
    assert (payload["k1"], payload["k2"]) == pytest.approx((15.0, 6.0), rel=1e-12)
    assert payload["simulations"] == 2 and payload["model"] == str(model)
    for extra, message in [
        (["--model", str(model), "--k1", "3"], "give it, or --k1 and --k2, not both"),
        (["--k1", "3"], "falsify needs --k1 and --k2, or --model"),
    ]:
        refused = runner.invoke(app, [*common, *extra])
        assert refused.exit_code == 2 and message in refused.stderr, refused.output


def test_the_result_counts_each_distinct_run_once():
    from cbfsweep.search.falsify import FalsifyResult, Trial

    def trial(run_id: str, status: str, clearance: float, collided: bool) -> Trial:
        return Trial({}, run_id, status, clearance, collided, clearance)

    trials = (
        trial("a", "good", 0.05, False),
        trial("b", "diverged", math.nan, True),  # collided, then diverged
        trial("b", "diverged", math.nan, True),  # the same plant proposed again
        trial("c", "collided", -0.02, True),
        trial("d", "diverged", math.nan, False),
    )
    result = FalsifyResult(trials[1], SHORT, trials, 4, 4, 1)
    assert (result.collisions, result.divergences, result.first_collision) == (2, 2, 2)
    assert result.least_clearance == -0.02
    clear = FalsifyResult(trials[0], SHORT, trials[:1], 1, 1, 1)
    assert clear.collisions == 0 and clear.first_collision is None
