"""Inputs a hostile reviewer tried: a one-joint arm, malformed JSON, absurd tables, huge bounds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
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
