"""The report's modules: one concept each, no SQL; the ranking and provenance of their owners."""

from __future__ import annotations

import ast
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import cbfsweep
from cbfsweep.cli import app
from cbfsweep.render.report_source import scored_runs
from cbfsweep.render.report_tables import best_table, provenance_table
from cbfsweep.results.score import rank_runs
from cbfsweep.results.store import Store

PACKAGE = Path(cbfsweep.__file__).parent
#: The modules that render a report: they read the store only through its public methods.
RENDER_MODULES = [
    *sorted((PACKAGE / "render").glob("*.py")),
    PACKAGE / "cli" / "report_cmd.py",
]
SQL_TEXT = re.compile(r"\b(SELECT|INSERT|UPDATE|DELETE|CREATE)\b.*\b(FROM|INTO|SET|TABLE)\b", re.I)


@pytest.mark.parametrize("path", RENDER_MODULES, ids=lambda p: p.name)
def test_a_render_module_holds_no_sql_and_no_private_name_of_another_module(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            assert not SQL_TEXT.search(node.value), f"{path.name}:{node.lineno}: SQL text"
        if isinstance(node, ast.Attribute):
            assert node.attr != "connection", f"{path.name}:{node.lineno}: store.connection"
        if isinstance(node, ast.ImportFrom):
            private = [a.name for a in node.names if a.name.startswith("_")]
            assert not private, f"{path.name}:{node.lineno}: imports private {private}"


@pytest.mark.parametrize("path", RENDER_MODULES, ids=lambda p: p.name)
def test_a_render_module_is_under_400_lines(path: Path):
    assert len(path.read_text(encoding="utf-8").splitlines()) < 400


@pytest.fixture(scope="module")
def two_sweeps_db(smoke_db: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke database with a second, unfinished sweep that simulated no run."""
    folder = tmp_path_factory.mktemp("provenance")
    path = folder / smoke_db.name
    shutil.copy(smoke_db, path)
    shutil.copytree(Path(f"{smoke_db}-trajectories"), Path(f"{path}-trajectories"))
    with Store.open(path) as store:
        first = store.sweeps_frame().sort_values("id").iloc[0]
        with store.connection:  # a test may write what no command writes
            store.connection.execute(
                "INSERT INTO sweeps (grid_name, grid_json, scenario_hash, scenario_json, solver, "
                "packages_json, git_revision, machine, backend, jobs, n_runs, started_at, "
                "finished_at) SELECT 'unfinished', grid_json, scenario_hash, scenario_json, "
                "solver, '', NULL, 'm1', backend, 1, 5, started_at, NULL FROM sweeps WHERE id = ?",
                (int(first["id"]),),
            )
    return path


def test_provenance_counts_each_sweeps_runs_as_the_runs_table_does(two_sweeps_db: Path):
    with Store.open(two_sweeps_db, read_only=True) as store:
        table = provenance_table(store)
        sweeps = store.sweeps_frame()
        per_sweep = store.runs_frame()["sweep_id"].value_counts()
    assert list(table["sweep"]) == sorted(sweeps["id"])
    for row in table.itertuples():
        assert row.simulated == int(per_sweep.get(row.sweep, 0))
    unfinished = table[table["grid"] == "unfinished"].iloc[0]
    assert unfinished["finished"] == "(unfinished)" and unfinished["git"] == ""
    assert np.isnan(unfinished["wall_s"]) and np.isnan(unfinished["runs_per_s"])
    assert unfinished["versions"] == "" and unfinished["simulated"] == 0
    finished = table[table["grid"] != "unfinished"]
    assert (finished["wall_s"] > 0).all()
    assert np.allclose(finished["runs_per_s"], finished["simulated"] / finished["wall_s"])


def test_best_table_picks_the_first_of_the_one_ranking(smoke_db: Path):
    with Store.open(smoke_db, read_only=True) as store:
        runs = scored_runs(store)
    best = best_table(runs).set_index("r_o")
    first = rank_runs(runs).query("rank == 1").set_index("r_o")
    assert list(best.index) == list(first.index)
    for column in ("k1", "k2", "score"):
        assert best[column].equals(first[column].astype(best[column].dtype)), column


def test_best_table_breaks_ties_by_k1_then_k2_then_run_id():
    runs = pd.DataFrame(
        {
            "run_id": ["d", "c", "b", "a", "e"],
            "r_o": 0.2,
            "status": ["good", "good", "good", "good", "collided"],
            "k1": [2.0, 1.0, 1.0, 1.0, 0.5],
            "k2": [1.0, 3.0, 2.0, 2.0, 1.0],
            "score": [0.9, 0.9, 0.9, 0.9, 0.0],
            "min_clearance": [0.1, 0.2, 0.3, 0.4, -0.1],
            "ctrl_effort": 1.0,
            "track_sep": 1.0,
        }
    )
    best = best_table(runs).iloc[0]
    assert (best["k1"], best["k2"], best["min_clearance"]) == (1.0, 2.0, 0.4)  # run "a"
    assert (best["runs"], best["good"], best["collided"]) == (5, 4, 1)


def test_the_report_draws_only_the_grid_runs(smoke_db: Path, tmp_path: Path):
    """Runs a search added are left out; they still count in the score's minima, as in
    ``cbfsweep score``."""
    path = tmp_path / smoke_db.name
    shutil.copy(smoke_db, path)
    shutil.copytree(Path(f"{smoke_db}-trajectories"), Path(f"{path}-trajectories"))
    with Store.open(path, read_only=True) as store:
        before = scored_runs(store)
        r_o = float(before["r_o"].iloc[0])
    result = CliRunner().invoke(
        app,
        [
            *("search", "--db", str(path), "--r-o", f"{r_o}"),
            *("--strategy", "random", "--budget", "2", "--seed", "1"),
        ],
    )
    assert result.exit_code == 0, result.output
    with Store.open(path, read_only=True) as store:
        searched = set(store.runs_frame()["run_id"]) - set(before["run_id"])
        after = scored_runs(store)
    assert searched, "the search added no run off the grid"
    assert set(after["run_id"]) == set(before["run_id"])
    counts = ["r_o", "runs", "good", "collided", "stalled", "failed"]  # scores: see docstring
    pd.testing.assert_frame_equal(best_table(after)[counts], best_table(before)[counts])
