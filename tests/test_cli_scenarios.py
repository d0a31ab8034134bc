"""Matching a TOML file to its scenario hash: ``cbfsweep scenarios`` and ``--scenario FILE``."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from model_db import FakeRun, build_db
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import Scenario, scenario_hash
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.dataset import resolve_scenario_hash
from cbfsweep.results.score import write_scores
from cbfsweep.results.store import Store

runner = CliRunner()

OTHER = Scenario(kp=90.0, r_pad=0.08)
RADII = (0.1, 0.2, 0.3)


def _one_error_line(result) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("cbfsweep: error:"), result.stderr
    return lines[0]


def _runs(k2: float) -> list[FakeRun]:
    return [FakeRun(r_o, k1, k2 + 10 * r_o) for r_o in RADII for k1 in (5.0, 10.0, 20.0)]


@pytest.fixture(scope="module")
def two_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Nine runs of the default scenario and twelve of :data:`OTHER`, scored."""
    path = tmp_path_factory.mktemp("two") / "two.sqlite"
    build_db(path, _runs(5.0))
    build_db(path, [*_runs(7.0), FakeRun(0.4, 10.0, 11.0)], scenario=OTHER)
    with Store.open(path) as store:
        write_scores(store)
    return path


@pytest.fixture(scope="module")
def other_toml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("toml") / "other.toml"
    path.write_text("[scenario]\nkp = 90.0\nr_pad = 0.08\n")
    return path


def test_scenarios_lists_hash_differences_and_run_count(two_db: Path):
    result = runner.invoke(app, ["scenarios", "--db", str(two_db), "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)["scenarios"]
    assert [(r["scenario_hash"], r["runs"]) for r in rows] == [
        (scenario_hash(OTHER), 10),
        (scenario_hash(Scenario()), 9),
    ]
    assert rows[0]["differs_from_default"] == {"r_pad": 0.08, "kp": 90.0}
    assert rows[1]["differs_from_default"] == {}
    assert rows[0]["scenario"] == OTHER.as_dict()
    human = runner.invoke(app, ["scenarios", "--db", str(two_db)])
    assert human.exit_code == 0, human.output
    assert scenario_hash(OTHER) in human.stdout and "kp = 90.0" in human.stdout
    assert "(the default)" in human.stdout


def test_dataset_takes_a_toml_file_for_its_hash(two_db: Path, other_toml: Path, tmp_path: Path):
    by_file, by_hash = tmp_path / "file.csv", tmp_path / "hash.csv"
    for option, out in (
        (["--scenario", str(other_toml)], by_file),
        (["--scenario-hash", scenario_hash(OTHER)], by_hash),
    ):
        result = runner.invoke(app, ["dataset", "--db", str(two_db), "--out", str(out), *option])
        assert result.exit_code == 0, result.output
    pd.testing.assert_frame_equal(pd.read_csv(by_file), pd.read_csv(by_hash))
    assert sorted(pd.read_csv(by_file)["r_o"].unique()) == [0.1, 0.2, 0.3, 0.4]


def test_several_scenarios_and_no_choice_say_how_to_choose(two_db: Path, tmp_path: Path):
    line = _one_error_line(
        runner.invoke(app, ["dataset", "--db", str(two_db), "--out", str(tmp_path / "t.csv")])
    )
    assert "--scenario-hash" in line and "--scenario FILE" in line and "cbfsweep scenarios" in line
    assert not (tmp_path / "t.csv").exists()


def test_conflicting_or_unknown_scenarios_are_refused(
    two_db: Path, other_toml: Path, tmp_path: Path
):
    default_hash = scenario_hash(Scenario())
    out = tmp_path / "t.csv"
    both = ["--scenario", str(other_toml), "--scenario-hash", default_hash]
    line = _one_error_line(
        runner.invoke(app, ["dataset", "--db", str(two_db), "--out", str(out), *both])
    )
    assert "name different scenarios" in line
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[scenario]\nkp = 80.0\n")
    line = _one_error_line(
        runner.invoke(
            app, ["dataset", "--db", str(two_db), "--out", str(out), "--scenario", str(unknown)]
        )
    )
    assert "no runs of this scenario" in line and scenario_hash(OTHER) in line
    broken = tmp_path / "broken.toml"
    broken.write_text("[scenario\n")
    assert "malformed TOML" in _one_error_line(
        runner.invoke(
            app, ["dataset", "--db", str(two_db), "--out", str(out), "--scenario", str(broken)]
        )
    )
    assert not out.exists()


def test_resolve_scenario_hash(two_db: Path, other_toml: Path):
    with Store.open(two_db) as store:
        assert resolve_scenario_hash(store, scenario_file=other_toml) == scenario_hash(OTHER)
        same = resolve_scenario_hash(store, scenario_hash(OTHER), other_toml)
        assert same == scenario_hash(OTHER)
        default = scenario_hash(Scenario())
        assert resolve_scenario_hash(store, default) == default
        with pytest.raises(ConfigError, match="choose one"):
            resolve_scenario_hash(store)
