"""What the readable (not --json) output of simulate, runs, score, dataset and search says: the
arm's and the meshes' clearance where a run has them, the best run of each grid radius with
its clearances, the runs outside the grid apart from the grid's, counts in words that agree,
and a search's score next to the grid best only on one named scale."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from test_search_oracle import GAINS, RADII, quality
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario, run_id, scenario_hash
from cbfsweep.core.metrics import TRAJECTORY_COLUMNS, Metrics
from cbfsweep.pipeline.sweep import start_sweep
from cbfsweep.results.store import RunRecord, Store

runner = CliRunner()
#: Wide enough that no table cell wraps (a run id is 24 characters).
WIDE = {"COLUMNS": "250"}

EE = Scenario()
ARM = Scenario(bodies="arm")
#: Held-out radius of the validation sweep: it has no grid run.
HELD_OUT = 0.12


def arm_clearance(spec: RunSpec) -> float:
    """A made-up body-sphere clearance [m]: below the end effector's, negative at κ2 = 3."""
    return 0.08 if spec.k2 != 3.0 else -0.02


def mesh_clearance(spec: RunSpec) -> float:
    """A made-up mesh clearance [m], distinct per gain pair."""
    return round(0.05 + 0.001 * spec.k1 + 0.0001 * spec.k2, 6)


def record(scenario: Scenario, key: str, spec: RunSpec) -> RunRecord:
    """A stored run with :func:`test_search_oracle.quality`'s outcome and made-up clearances."""
    q = quality(spec.r_o if spec.r_o in RADII else 0.3, spec.k1, spec.k2)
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
        qp_first_failure_t=math.nan,
        max_velocity_ratio=1.0,
        max_effort_ratio=0.5,
        steps=12000,
        wall_time_s=0.3,
        min_clearance_arm=arm_clearance(spec),
        collided_arm=arm_clearance(spec) < 0,
        closest_body="forearm_link",
        closest_obstacle=0,
        min_clearance_mesh=mesh_clearance(spec),
    )
    return RunRecord(
        run_id(scenario, spec, "closed-form"),
        key,
        "closed-form",
        spec,
        "good" if good else "collided",
        None,
        metrics,
        np.zeros((2, len(TRAJECTORY_COLUMNS))),
    )


def write_sweep(store: Store, name: str, specs: list[RunSpec], scenario: Scenario) -> None:
    key = store.add_scenario(scenario)
    sweep_id = start_sweep(
        store, name=name, grid_json=name, scenario=scenario, solver="closed-form", n_runs=len(specs)
    )
    store.write_results([record(scenario, key, spec) for spec in specs], sweep_id)
    store.finish_sweep(sweep_id)


def grid(radii: tuple[float, ...]) -> list[RunSpec]:
    return [RunSpec(r, k1, k2) for r in radii for k1 in GAINS for k2 in GAINS]


@pytest.fixture(scope="module")
def ee_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The end-effector scenario's grid at RADII, a validation sweep at HELD_OUT (and one
    training radius) and a search's off-grid run; scored."""
    path = tmp_path_factory.mktemp("output") / "ee.sqlite"
    with Store.create_or_open(path) as store:
        write_sweep(store, "fixture", grid(RADII), EE)
        held_out = [
            RunSpec(HELD_OUT, 5.0, 5.0),
            RunSpec(HELD_OUT, 5.0, 1.0),
            RunSpec(0.2, 7.0, 4.0),
        ]
        write_sweep(store, "validate:mlp", held_out, EE)
        write_sweep(store, "search:greedy", [RunSpec(0.2, 6.0, 3.0)], EE)
    return path


@pytest.fixture(scope="module")
def arm_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A whole-arm scenario's grid at 0.3 m and the end-effector one's at 0.2 m."""
    path = tmp_path_factory.mktemp("output") / "arm.sqlite"
    with Store.create_or_open(path) as store:
        write_sweep(store, "arm", grid((0.3,)), ARM)
        write_sweep(store, "ee", grid((0.2,)), EE)
    return path


def invoke(*args: str) -> str:
    result = runner.invoke(app, list(args), env=WIDE)
    assert result.exit_code == 0, result.output
    return result.stdout


def row_of(text: str, *cells: str) -> list[str]:
    """The cells of the one table row of ``text`` that starts with ``cells``."""
    rows = [re.split(r"\s*[│┃|]\s*|\s{2,}", line.strip(" │┃")) for line in text.splitlines()]
    found = [row for row in rows if row[: len(cells)] == list(cells)]
    assert len(found) == 1, (cells, text)
    return found[0]


def header_of(text: str, first: str) -> list[str]:
    return row_of(text, first)


# --- runs --------------------------------------------------------------------------------


def test_runs_shows_the_arm_clearance_only_where_the_scenario_protects_the_arm(arm_db: Path):
    text = invoke("runs", "--db", str(arm_db))
    header = header_of(text, "run_id")
    assert "min_clearance_arm [m]" in header and "min_clearance_mesh [m]" in header
    arm_col, mesh_col = (
        header.index("min_clearance_arm [m]"),
        header.index("min_clearance_mesh [m]"),
    )
    for scenario, radius in ((ARM, 0.3), (EE, 0.2)):
        spec = RunSpec(radius, 10.0, 3.0)
        row = row_of(text, run_id(scenario, spec, "closed-form"))
        assert row[mesh_col] == f"{mesh_clearance(spec):.4f}"
        # the ee scenario's arm clearance is its end-effector sphere's: not shown as the arm's
        assert row[arm_col] == (f"{arm_clearance(spec):.4f}" if scenario is ARM else "")
    payload = json.loads(invoke("runs", "--db", str(arm_db), "--json"))
    stored = {r["run_id"]: r for r in payload["runs"]}
    ee_run = stored[run_id(EE, RunSpec(0.2, 10.0, 3.0), "closed-form")]
    assert ee_run["min_clearance_arm"] == arm_clearance(RunSpec(0.2, 10.0, 3.0))  # JSON: as stored


def test_runs_of_the_end_effector_alone_shows_no_arm_column(ee_db: Path):
    header = header_of(invoke("runs", "--db", str(ee_db)), "run_id")
    assert "min_clearance_mesh [m]" in header
    assert "min_clearance_arm [m]" not in header


# --- score -------------------------------------------------------------------------------


def test_score_names_the_best_run_and_its_clearances(ee_db: Path):
    text = invoke("score", "--db", str(ee_db)).partition("other runs")[0]
    header = header_of(text, "r_o [m]")
    for name in ("best run", "min_clearance [m]", "min_clearance_mesh [m]"):
        assert name in header, header
    assert "min_clearance_arm [m]" not in header  # no scenario protects the arm
    for radius in RADII:
        spec = RunSpec(radius, *((5.0, 3.0) if radius == 0.2 else (10.0, 5.0)))
        row = dict(zip(header, row_of(text, f"{radius:g}"), strict=True))
        assert row["best run"] == run_id(EE, spec, "closed-form")
        assert row["κ1, κ2"] == f"({spec.k1:g}, {spec.k2:g})"
        assert row["min_clearance [m]"] == "0.1000"
        assert row["min_clearance_mesh [m]"] == f"{mesh_clearance(spec):.4f}"


def test_score_keeps_held_out_and_search_runs_out_of_the_grid_table(ee_db: Path):
    text = invoke("score", "--db", str(ee_db))
    grid_part, _, other_part = text.partition("other runs (held-out validation, searches)")
    assert "grid runs, ranked per r_o" in grid_part
    assert other_part, text
    grid_radii = [row[0] for row in _rows(grid_part) if re.fullmatch(r"[\d.]+", row[0])]
    assert grid_radii == [f"{r:g}" for r in RADII]  # not 0.12
    # grid radius 0.2 counts its 16 grid runs, not the validation's and the search's run
    assert row_of(grid_part, "0.2")[1] == "16"
    other = {row[0]: row[1:7] for row in _rows(other_part) if re.fullmatch(r"[\d.]+", row[0])}
    assert other == {"0.12": ["2", "1", "1", "0", "0", "0"], "0.2": ["2", "2", "0", "0", "0", "0"]}
    payload = json.loads(invoke("score", "--db", str(ee_db), "--json"))
    radii = {r["r_o"]: r for r in payload["radii"]}
    assert radii[HELD_OUT]["runs"] == 2 and radii[HELD_OUT]["grid_runs"] == 0
    assert radii[0.2]["runs"] == 18 and radii[0.2]["grid_runs"] == 16
    spec = RunSpec(0.2, 5.0, 3.0)
    assert radii[0.2]["run_id"] == run_id(EE, spec, "closed-form")
    assert radii[0.2]["min_clearance_mesh"] == mesh_clearance(spec)


def _rows(text: str) -> list[list[str]]:
    return [re.split(r"\s{1,}", line.strip()) for line in text.splitlines() if line.strip()]


def test_score_shows_the_arm_clearance_of_a_whole_arm_best(arm_db: Path):
    text = invoke("score", "--db", str(arm_db))
    header = header_of(text, "scenario")
    assert "min_clearance_arm [m]" in header
    arm_col = header.index("min_clearance_arm [m]")
    arm_row = row_of(text, scenario_hash(ARM), "0.3")
    ee_row = row_of(text, scenario_hash(EE), "0.2")
    best = RunSpec(0.3, 10.0, 5.0)
    assert arm_row[header.index("best run")] == run_id(ARM, best, "closed-form")
    assert arm_row[arm_col] == f"{arm_clearance(best):.4f}"
    assert ee_row[arm_col] == "—"


# --- simulate ----------------------------------------------------------------------------

#: A short whole-arm run at a radius where the obstacle is on the path.
ARM_SCENARIO = '[scenario]\nbodies = "arm"\nt_move = 0.6\nt_end = 0.7\n'


def metric_rows(text: str) -> dict[str, str]:
    """The ``metric: value`` rows of simulate's table."""
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in re.split(r"[│┃]", line) if c.strip()]
        if len(cells) >= 2:
            rows[cells[0]] = cells[1]
    return rows


def test_simulate_shows_the_arm_and_mesh_clearance_of_a_whole_arm_run(tmp_path: Path):
    scenario = tmp_path / "arm.toml"
    scenario.write_text(ARM_SCENARIO)
    args = ["simulate", "--scenario", str(scenario), "--r-o", "0.4"]
    payload = json.loads(invoke(*args, "--json"))
    rows = metric_rows(invoke(*args))
    assert rows["min_clearance_arm (body spheres)"] == f"{payload['min_clearance_arm']:.4f}"
    assert rows["min_clearance_mesh (URDF meshes)"] == f"{payload['min_clearance_mesh']:.4f}"
    closest = f"{payload['closest_body']} / {payload['closest_obstacle']}"
    assert rows["closest body / obstacle"] == closest


def test_simulate_of_the_end_effector_alone_shows_the_meshes_but_not_the_arm(tmp_path: Path):
    scenario = tmp_path / "ee.toml"
    scenario.write_text("[scenario]\nt_move = 0.6\nt_end = 0.7\n")
    args = ["simulate", "--scenario", str(scenario), "--r-o", "0.4"]
    payload = json.loads(invoke(*args, "--json"))
    rows = metric_rows(invoke(*args))
    assert rows["min_clearance_mesh (URDF meshes)"] == f"{payload['min_clearance_mesh']:.4f}"
    assert not any(name.startswith("min_clearance_arm") for name in rows)
    assert set(payload) >= {"min_clearance_arm", "closest_body", "min_clearance_mesh"}


# --- dataset -----------------------------------------------------------------------------


def test_dataset_counts_in_words_that_agree(ee_db: Path, tmp_path: Path):
    invoke("score", "--db", str(ee_db))
    one = invoke("dataset", "--db", str(ee_db), "--top-k", "1", "--out", str(tmp_path / "a.csv"))
    assert "wrote 2 rows (2 radii, top 1)" in one
    with Store.create_or_open(tmp_path / "single.sqlite") as store:
        write_sweep(store, "fixture", grid((0.2,)), EE)
    single = tmp_path / "single.sqlite"
    invoke("score", "--db", str(single))
    text = invoke("dataset", "--db", str(single), "--top-k", "1", "--out", str(tmp_path / "b.csv"))
    assert "wrote 1 row (1 radius, top 1)" in text
    assert "1 radii" not in text and "1 rows" not in text


# --- search ------------------------------------------------------------------------------


def test_an_oracle_search_puts_its_answer_and_the_grid_best_on_the_grid_scale(ee_db: Path):
    key = scenario_hash(EE)
    args = ["search", "--r-o", "0.2", "--db", str(ee_db), "--oracle", "--scenario-hash", key]
    payload = json.loads(invoke(*args, "--json"))
    text = invoke(*args)
    own, grid_line = text.splitlines()[1:3]
    assert own.strip().startswith(f"search score {payload['score']:.4f}: scored among the search's")
    assert "not comparable with a grid score" in own
    share = payload["grid_score"] / payload["grid_best"]
    assert grid_line.strip() == (
        f"grid score {payload['grid_score']:.4f} against the grid best "
        f"{payload['grid_best']:.4f}, {share:.1%} of it (regret {payload['regret']:.1%}); both "
        f"scored among the {payload['grid_runs']} grid runs of r_o = 0.2 m"
    )
    assert payload["grid_runs"] == 16
    assert math.isclose(1 - share, payload["regret"], rel_tol=1e-12, abs_tol=1e-15)
