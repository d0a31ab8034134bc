"""``train --db`` of a family table built by search (a database with no grid runs, as
``build-dataset`` and ``make family`` leave it): the model records the family's scenario, so
``predict --simulate`` runs there, not in the default 12 s scenario."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from test_cli_output import record
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario, scenario_hash
from cbfsweep.pipeline.surrogate import PAPER_GAIN_RANGE
from cbfsweep.pipeline.sweep import start_sweep
from cbfsweep.results.store import Store

runner = CliRunner()

#: Two points of a family in t_move and t_end (t_end = t_move + 0.1 s), short runs.
POINTS = (Scenario(t_move=0.6, t_end=0.7), Scenario(t_move=0.8, t_end=0.9))
RADII = (0.2, 0.3)


@pytest.fixture(scope="module")
def family(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(database, table): the searches' runs of each point, and the table build-dataset writes
    from them (r_o, the features, k1, k2, score, rank, scenario_hash)."""
    folder = tmp_path_factory.mktemp("family")
    db = folder / "family.sqlite"
    rows = []
    with Store.create_or_open(db) as store:
        for point in POINTS:
            key = store.add_scenario(point)
            specs = [RunSpec(r, k1, 3.0) for r in RADII for k1 in (5.0, 10.0)]
            sweep_id = start_sweep(
                store,
                name="search:greedy",
                grid_json="{}",
                scenario=point,
                solver="closed-form",
                n_runs=len(specs),
            )
            store.write_results([record(point, key, spec) for spec in specs], sweep_id)
            store.finish_sweep(sweep_id)
            for r_o in RADII:
                for rank, k1 in enumerate((5.0, 10.0), 1):
                    rows.append(
                        {
                            "r_o": r_o,
                            "t_move": point.t_move,
                            "t_end": point.t_end,
                            "k1": k1 + 10 * point.t_move,
                            "k2": 3.0 + 5 * r_o,
                            "score": 1.0 / rank,
                            "rank": rank,
                            "scenario_hash": key,
                        }
                    )
    table = folder / "search_top2.csv"
    pd.DataFrame(rows).to_csv(table, index=False)
    return db, table


def invoke(*args: str) -> str:
    result = runner.invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.stdout


def test_a_model_of_a_search_built_family_records_its_scenario(
    family: tuple[Path, Path], tmp_path: Path
) -> None:
    db, table = family
    model = tmp_path / "gains.skops"
    trained = json.loads(
        invoke("train", "--dataset", str(table), "--db", str(db), "--out", str(model), "--json")
    )
    metadata = trained["metadata"]
    assert metadata["scenario_hash"] == scenario_hash(POINTS[0])
    assert list(metadata["gain_range"]) == list(PAPER_GAIN_RANGE)  # no grid runs to take it from
    text = invoke("train", "--dataset", str(table), "--db", str(db), "--out", str(model))
    assert "records no scenario" not in text
    assert f"the model records scenario {scenario_hash(POINTS[0])}" in text

    first = tmp_path / "first.toml"  # the family's first point
    first.write_text("[scenario]\nt_move = 0.6\nt_end = 0.7\n")
    args = ["predict", "--model", str(model), "--r-o", "0.25", "--scenario", str(first)]
    predicted = json.loads(invoke(*args, "--simulate", "--json"))
    assert predicted["scenario_hash"] == scenario_hash(POINTS[0])
    assert predicted["steps"] == 700  # t_end = 0.7 s at dt = 1 ms, not the default's 12000

    other = tmp_path / "point.toml"  # an off-grid point: differs in the learned features only
    other.write_text("[scenario]\nt_move = 0.7\nt_end = 0.8\n")
    at = invoke("predict", "--model", str(model), "--r-o", "0.25", "--scenario", str(other))
    assert "t_move = 0.7" in at and "t_end = 0.8" in at

    unlike = tmp_path / "unlike.toml"  # differs from the family in a field it did not learn
    unlike.write_text("[scenario]\nt_move = 0.6\nt_end = 0.7\nkp = 50.0\n")
    args = ["predict", "--model", str(model), "--r-o", "0.25", "--scenario", str(unlike)]
    refused = runner.invoke(app, [*args, "--simulate"])
    assert refused.exit_code == 2 and "kp" in refused.stderr


def test_a_single_scenario_table_still_needs_grid_runs(
    family: tuple[Path, Path], tmp_path: Path
) -> None:
    db, table = family
    single = tmp_path / "single.csv"
    frame = pd.read_csv(table)
    frame = frame[frame["scenario_hash"] == scenario_hash(POINTS[0])]
    frame[["r_o", "k1", "k2", "score", "rank"]].to_csv(single, index=False)
    result = runner.invoke(
        app,
        ["train", "--dataset", str(single), "--db", str(db), "--out", str(tmp_path / "m.skops")],
    )
    assert result.exit_code == 2
    assert "no grid runs" in result.stderr


def test_a_family_table_without_db_says_what_predict_will_run(
    family: tuple[Path, Path], tmp_path: Path
) -> None:
    _, table = family
    text = invoke("train", "--dataset", str(table), "--out", str(tmp_path / "m.skops"))
    said = " ".join(text.split())
    assert "unchecked against the family's" in said
    assert "give --db, the database the family was built in" in said
