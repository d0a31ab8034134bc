"""Inputs a hostile reviewer tried: a one-joint arm, malformed JSON, absurd tables, huge bounds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_bad_input import assert_one_error_line, run_main
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.core.robot import Robot
from cbfsweep.core.simulate import Simulator
from cbfsweep.results.store import Store

runner = CliRunner()

#: A pendulum: one revolute joint about y, 1 kg at 0.5 m below the joint, the tip at 1 m.
PENDULUM_URDF = """<?xml version="1.0"?>
<robot name="pendulum">
  <link name="base"/>
  <link name="arm">
    <inertial><origin xyz="0 0 -0.5"/><mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="arm"/><axis xyz="0 1 0"/>
    <limit effort="100" velocity="10" lower="-6" upper="6"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="arm"/><child link="tip"/><origin xyz="0 0 -1"/>
  </joint>
</robot>
"""


def _pendulum(tmp_path: Path, **overrides: object) -> Scenario:
    urdf = tmp_path / "pendulum.urdf"
    urdf.write_text(PENDULUM_URDF)
    fields: dict[str, object] = dict(
        urdf=str(urdf),
        frame="tip",
        q0=(0.3,),
        sweep_joint=0,
        sweep_angle=1.0,
        t_move=1.0,
        t_end=1.5,
    )
    fields.update(overrides)
    return Scenario(**fields)  # type: ignore[arg-type]


def _pendulum_toml(tmp_path: Path, extra: str = "") -> Path:
    urdf = tmp_path / "pendulum.urdf"
    urdf.write_text(PENDULUM_URDF)
    path = tmp_path / "pendulum.toml"
    path.write_text(
        f"[scenario]\nurdf = '{urdf}'\nframe = 'tip'\nq0 = [0.3]\nsweep_joint = 0\n"
        f"sweep_angle = 1.0\nt_move = 1.0\nt_end = 1.5\n{extra}"
    )
    return path


def test_a_one_joint_arm_has_the_pendulum_s_dynamics(tmp_path: Path):
    robot = Robot(_pendulum(tmp_path))
    q, v = np.array([0.3]), np.array([0.7])
    assert robot.nv == 1
    # M = m l_c² + I_yy, G = m g l_c sin q (about +y, the mass hangs at −z)
    np.testing.assert_allclose(robot.mass_matrix(q), [[1.0 * 0.5**2 + 0.01]], rtol=1e-12)
    np.testing.assert_allclose(robot.gravity_torque(q), [9.81 * 0.5 * np.sin(0.3)], rtol=1e-12)
    J = robot.jacobian(q)
    assert J.shape == (3, 1)
    eps = 1e-6
    fd = (robot.position(q + eps) - robot.position(q - eps)) / (2 * eps)
    np.testing.assert_allclose(J[:, 0], fd, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(robot.nonlinear_effects(q, v), robot.gravity_torque(q), rtol=1e-12)


def test_a_one_joint_arm_tracks_with_the_obstacle_away_and_the_filter_holds_it_off(
    tmp_path: Path,
):
    free = Simulator(_pendulum(tmp_path, obstacle_offset=(0.0, 0.0, 5.0))).run(
        RunSpec(0.2, 10.0, 10.0)
    )
    assert free.metrics.qp_active_fraction == 0.0 and free.metrics.good_run
    assert free.metrics.end_error < 1e-4
    held = Simulator(_pendulum(tmp_path)).run(RunSpec(0.2, 10.0, 10.0))
    # one joint cannot go around the obstacle on its path: the filter stops it short (h > 0)
    assert held.metrics.min_h > 0.0 and not held.metrics.collided
    assert held.metrics.qp_active_fraction > 0.5 and held.metrics.qp_failures == 0


def test_a_one_joint_arm_runs_through_simulate_and_run(tmp_path: Path):
    scenario = _pendulum_toml(tmp_path)
    done = runner.invoke(app, ["simulate", "--scenario", str(scenario), "--json"])
    assert done.exit_code == 0, done.output
    assert json.loads(done.stdout)["outcome"] == "stalled"
    db = tmp_path / "one.sqlite"
    swept = runner.invoke(
        app, ["run", "--grid", "smoke", "--scenario", str(scenario), "--db", str(db), "--json"]
    )
    assert swept.exit_code == 0, swept.output
    summary = json.loads(swept.stdout.strip().splitlines()[-1])
    assert summary["total"] == 18 and summary["failed"] == 0
    with Store.open(db, read_only=True) as store:
        assert set(store.runs_frame()["status"]) <= {"good", "collided", "stalled"}


# --- JSON that is not what it should be -------------------------------------------------------

DEEP = "[" * 100_000 + "]" * 100_000
SHALLOW_BUT_DEEP = '{"a": ' * 40 + "1" + "}" * 40


@pytest.fixture(scope="module")
def tiny_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A database of one short run (0.3 s)."""
    folder = tmp_path_factory.mktemp("tiny")
    grid = folder / "one.toml"
    grid.write_text(
        "[grid]\nr_o = [0.2]\nk1 = [10]\nk2 = [10]\n[scenario]\nt_move = 0.2\nt_end = 0.3\n"
    )
    db = folder / "one.sqlite"
    done = runner.invoke(app, ["run", "--grid", str(grid), "--db", str(db)])
    assert done.exit_code == 0, done.output
    return db


def _family(folder: Path, **files: str) -> Path:
    folder.mkdir()
    build = {
        "per_search": [{"r_o": 0.2, "k1": 10.0, "k2": 10.0, "simulations": 3}],
        "simulations": 3,
        "grid_runs": 9,
        "fraction": 1 / 3,
        "features": ["obstacle_phase"],
        "strategy": "greedy",
    }
    (folder / "build.json").write_text(json.dumps(build))
    for name, text in files.items():
        (folder / f"{name}.json").write_text(text)
    return folder


@pytest.mark.parametrize(
    ("files", "needles"),
    [
        ({"build": DEEP}, ("build.json", "nested deeper than 32")),
        ({"build": SHALLOW_BUT_DEEP}, ("build.json", "nested 40 levels deep, more than 32")),
        ({"offgrid": DEEP}, ("offgrid.json", "nested deeper")),
        ({"build": '{"per_search": []}'}, ("build.json", "simulations: missing")),
        (
            {
                "build": json.dumps(
                    {
                        "per_search": [{"r_o": "0.2", "simulations": 3}],
                        "simulations": 3,
                        "grid_runs": 9,
                        "fraction": 0.3,
                        "features": [],
                        "strategy": "greedy",
                    }
                )
            },
            ("build.json", "per_search[0].r_o: expected a number, got str"),
        ),
        (
            {"train_mlp": '{"loso": {}, "loso_folds": [{"scenario_hash": 1}]}'},
            ("train_mlp.json", "loso_folds[0].scenario_hash: expected a string, got int 1"),
        ),
        (
            {"offgrid": '{"points": [], "refine": "8"}'},
            ("offgrid.json", "refine: expected an integer, got str"),
        ),
        (
            {"grid_train_mlp": '{"loso": []}'},
            ("grid_train_mlp.json", "loso: expected an object, got a list"),
        ),
        ({"loso_mlp": "{not json"}, ("loso_mlp.json", "not valid JSON")),
    ],
)
def test_a_family_folder_s_bad_json_is_one_line_naming_file_and_field(
    tiny_db: Path, tmp_path: Path, files: dict[str, str], needles: tuple[str, ...]
):
    folder = _family(tmp_path / "family", **files)
    out = tmp_path / "report"
    code, _, err = run_main(
        ["report", "--db", str(tiny_db), "--out", str(out), "--family", str(folder)]
    )
    assert_one_error_line(code, err, *needles)
    assert not out.exists()


def test_a_family_feature_of_the_wrong_type_is_named(tiny_db: Path, tmp_path: Path):
    folder = _family(tmp_path / "family")
    build = json.loads((folder / "build.json").read_text())
    build["per_search"][0]["obstacle_phase"] = [0.5]
    (folder / "build.json").write_text(json.dumps(build))
    code, _, err = run_main(
        ["report", "--db", str(tiny_db), "--out", str(tmp_path / "r"), "--family", str(folder)]
    )
    assert_one_error_line(
        code, err, "build.json", "per_search[0].obstacle_phase: expected a number"
    )


def test_deep_json_as_validation_is_one_line(tiny_db: Path, tmp_path: Path):
    deep = tmp_path / "validation.json"
    deep.write_text(DEEP)
    code, _, err = run_main(
        ["report", "--db", str(tiny_db), "--out", str(tmp_path / "r"), "--validation", str(deep)]
    )
    assert_one_error_line(code, err, str(deep), "nested deeper than 32")


def _model_with_metadata(tmp_path: Path, metadata: str) -> Path:
    import skops.io as sio

    from cbfsweep.pipeline.surrogate import TRUSTED_TYPES

    source = Path(__file__).parent / "data" / "old_model_mlp.skops"
    untrusted = sio.get_untrusted_types(file=source)
    assert set(untrusted) <= set(TRUSTED_TYPES)
    payload = sio.load(source, trusted=untrusted)
    payload["metadata"] = metadata
    path = tmp_path / "hostile.skops"
    sio.dump(payload, path)
    return path


@pytest.mark.parametrize(
    ("metadata", "needles"),
    [
        (DEEP, ("the model's metadata", "nested deeper than 32")),
        ('{"kind": 3}', ("the model's metadata", "kind: expected a string, got int 3")),
        (
            '{"kind": "mlp", "seed": 0, "target_space": "linear", "features": "r_o"}',
            ("the model's metadata", "features: expected a list, got str"),
        ),
    ],
)
def test_a_model_s_bad_metadata_is_one_line_naming_the_file(
    tmp_path: Path, metadata: str, needles: tuple[str, ...]
):
    model = _model_with_metadata(tmp_path, metadata)
    code, _, err = run_main(["predict", "--model", str(model), "--r-o", "0.2"])
    assert_one_error_line(code, err, str(model), *needles)


@pytest.mark.parametrize(
    ("stored", "needle"), [("{broken", "not valid JSON"), ("[1, 2]", "expected an object")]
)
def test_a_stored_scenario_that_does_not_parse_is_one_line(
    tiny_db: Path, tmp_path: Path, stored: str, needle: str
):
    import shutil
    import sqlite3

    db = tmp_path / "copy.sqlite"
    shutil.copy(tiny_db, db)
    with sqlite3.connect(db) as connection:
        connection.execute("UPDATE scenarios SET scenario_json = ?", (stored,))
    code, _, err = run_main(["scenarios", "--db", str(db)])
    assert_one_error_line(code, err, str(db), "scenario ", needle)


# --- a training table with absurd values ------------------------------------------------------


@pytest.mark.parametrize(
    ("column", "value", "needle"),
    [
        ("k1", "1e308", "row 3: k1 = 1e+308, beyond the ±1e+12"),
        ("r_o", "1e308", "row 3: r_o = 1e+308"),
        ("score", "-1e300", "row 3: score = -1e+300"),
        ("k2", "-5", "row 3: k2 must be positive, found -5"),
        ("score", "inf", "column score has 1 missing or non-finite value(s), the first in row 3"),
    ],
)
def test_a_training_table_with_absurd_values_names_the_row(
    tmp_path: Path, column: str, value: str, needle: str
):
    rows = [{"r_o": r, "k1": 10.0, "k2": 10.0, "score": 0.5, "rank": 1} for r in (0.1, 0.2, 0.3)]
    text = "r_o,k1,k2,score,rank\n" + "".join(
        ",".join(value if (i == 2 and key == column) else str(v) for key, v in row.items()) + "\n"
        for i, row in enumerate(rows)
    )
    table = tmp_path / "absurd.csv"
    table.write_text(text)
    out = tmp_path / "model.skops"
    code, _, err = run_main(["train", "--dataset", str(table), "--out", str(out)])
    assert_one_error_line(code, err, str(table), needle)
    assert not out.exists()


# --- bounds and small things ------------------------------------------------------------------

MODEL = Path(__file__).parent / "data" / "old_model_mlp.skops"


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["predict", "--model", str(MODEL), "--r-o", "0.2", "--refine", "1001"], ("1000",)),
        (
            [
                "search",
                "--db",
                "x.sqlite",
                "--oracle",
                "--r-o",
                "0.2",
                "--strategy",
                "random",
                "--budget",
                "5001",
            ],
            ("--oracle --budget is at most 5000", "got 5001"),
        ),
        (["compare-search", "--budget", "5001"], ("--budget", "5000")),
        (
            ["validate", "--db", "x.sqlite", "--model", str(MODEL), "--radii", "0.1,,0.2"],
            ("radius 2 of", "is empty"),
        ),
        (
            ["validate", "--db", "x.sqlite", "--model", str(MODEL), "--radii", "0.1,"],
            ("radius 2 of", "is empty"),
        ),
        (
            ["validate", "--db", "x.sqlite", "--model", str(MODEL), "--radii", "0.1,0.2,0.10"],
            ("radius 0.1 m is given twice",),
        ),
        (
            [
                "validate",
                "--db",
                "x.sqlite",
                "--model",
                str(MODEL),
                "--radii",
                ",".join(["0.1"] * 1001),
            ],
            ("1001 radii given, at most 1000",),
        ),
        (
            ["report", "--db", "x.sqlite", "--out", "r", "--predicted-radii", "0.1,0.1"],
            ("radius 0.1 m is given twice",),
        ),
    ],
)
def test_bounds_and_lists_are_one_line_with_the_limit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], needles: tuple[str, ...]
):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_main(args)
    assert_one_error_line(code, err, *needles)
    assert list(tmp_path.iterdir()) == []  # nothing created


def test_a_family_of_too_many_points_is_refused_before_it_is_built(tmp_path: Path):
    grid = tmp_path / "huge.toml"
    grid.write_text(
        "[grid]\nr_o = [0.2]\nk1 = [10]\nk2 = [10]\n[grid.scenario]\n"
        "obstacle_phase = {linspace = [0.3, 0.7, 1000]}\nt_move = {linspace = [7, 10, 1000]}\n"
    )
    db = tmp_path / "huge.sqlite"
    code, _, err = run_main(["run", "--grid", str(grid), "--db", str(db)])
    assert_one_error_line(code, err, "1000000 scenario points; the limit is 10000")
    assert not db.exists()


def test_a_body_without_a_radius_is_refused(tmp_path: Path):
    scenario = tmp_path / "body.toml"
    scenario.write_text("[scenario]\n[[scenario.bodies]]\nframe = 'wrist_2_link'\n")
    code, _, err = run_main(["simulate", "--scenario", str(scenario)])
    assert_one_error_line(code, err, str(scenario), "bodies[0] (frame wrist_2_link) needs a radius")


def test_a_fifo_as_the_urdf_is_not_a_regular_file(tmp_path: Path):
    import os

    fifo = tmp_path / "arm.urdf"
    os.mkfifo(fifo)
    scenario = tmp_path / "fifo.toml"
    scenario.write_text(f"[scenario]\nurdf = '{fifo}'\n")
    code, _, err = run_main(["simulate", "--scenario", str(scenario)])
    assert_one_error_line(code, err, f"urdf: {fifo} is not a regular file")


def test_locking_every_joint_warns_once(tmp_path: Path, caplog: pytest.LogCaptureFixture):
    robot = _pendulum(tmp_path, locked_joints=("j1",))
    with caplog.at_level("WARNING", logger="cbfsweep"):
        result = Simulator(robot).run(RunSpec(0.2, 10.0, 10.0))
    warnings = [r for r in caplog.records if "holds every joint" in r.getMessage()]
    assert len(warnings) == 1 and "the filter can never act" in warnings[0].getMessage()
    # and indeed: the filter never acts, the pendulum goes through the obstacle
    assert result.metrics.qp_active_fraction == 0.0 or result.metrics.collided
    assert result.metrics.collided


def test_a_warning_of_every_run_is_shown_once_with_a_count(tmp_path: Path):
    grid = tmp_path / "four.toml"
    grid.write_text(
        "[grid]\nr_o = [0.1, 0.2]\nk1 = [10]\nk2 = [10, 30]\n"
        "[scenario]\nt_move = 0.2\nt_end = 0.3\n"
    )
    db = tmp_path / "four.sqlite"
    code, _, err = run_main(["run", "--grid", str(grid), "--db", str(db)])
    assert code == 0, err
    trajectories = sorted((tmp_path / "four.sqlite-trajectories").rglob("*.parquet"))
    assert len(trajectories) == 4
    for path in trajectories:
        path.unlink()
    code, _, err = run_main(["run", "--grid", str(grid), "--db", str(db)])
    assert code == 0, err
    lines = err.splitlines()
    again = [line for line in lines if "trajectory file missing" in line]
    assert len(again) == 1, err
    summary = [line for line in lines if "more warning(s) like" in line]
    assert (
        len(summary) == 1
        and "3 more warning(s) like 'run %s: %s; it is simulated again'" in (summary[0])
    )
    assert lines.index(summary[0]) == len(lines) - 1  # at the end of the command
