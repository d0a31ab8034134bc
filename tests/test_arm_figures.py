"""Whole-arm figures: their data agree with the run's metrics, and they draw."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cbfsweep.core.config import BodySpec, ObstacleSpec, RunSpec, Scenario
from cbfsweep.core.simulate import Simulator
from cbfsweep.render.arm_figures import body_clearance, draw_body_clearance, draw_whole_arm
from cbfsweep.render.figures import save

SCENARIO = Scenario(
    t_end=6.0,
    t_move=5.0,
    bodies=(BodySpec("forearm_link", (0.0, 0.0, 0.1), 0.08),),
    obstacles=(
        ObstacleSpec(phase=0.5),
        ObstacleSpec(radius=0.1, phase=0.3, offset=(0.0, 0.3, 0.0), velocity=(0.0, -0.1, 0.0)),
    ),
)


def test_body_clearance_agrees_with_the_metrics_and_draws(tmp_path: Path):
    sim = Simulator(SCENARIO)
    result = sim.run(RunSpec(0.2, 10.0, 10.0))
    data = body_clearance(sim, result.trajectory_columns(), 0.2)
    assert data.clearance.shape == (len(result.trajectory), 2)
    # the metric is over every control step, the figure over the logged samples
    logged_min = float(np.nanmin(data.clearance))
    assert result.metrics.min_clearance_arm <= logged_min + 1e-12
    assert logged_min - result.metrics.min_clearance_arm < 5e-3
    # body 0 is the end-effector sphere: its logged clearance is the end effector's
    assert np.nanmin(data.clearance[:, 0]) >= result.metrics.min_clearance - 1e-12
    # the moving obstacle's centre moves by velocity × time between samples
    step = data.centres[1, 1] - data.centres[0, 1]
    assert np.allclose(step, np.array([0.0, -0.1, 0.0]) * (data.t[1] - data.t[0]))
    for name, fig in (("arm", draw_whole_arm(data)), ("clearance", draw_body_clearance(data))):
        path = save(fig, tmp_path / f"{name}.png")
        assert path.stat().st_size > 10_000


def test_simulate_writes_the_whole_arm_figures(tmp_path: Path):
    from typer.testing import CliRunner

    from cbfsweep.cli import app

    grid = tmp_path / "arm.toml"
    grid.write_text("[scenario]\nbodies = 'arm'\nt_end = 3.0\nt_move = 2.5\n")
    view, lines = tmp_path / "arm.png", tmp_path / "clearance.png"
    args = ["simulate", "--scenario", str(grid), "--arm-plot", str(view)]
    done = CliRunner().invoke(app, [*args, "--clearance-plot", str(lines)])
    assert done.exit_code == 0, done.output
    assert view.stat().st_size > 10_000 and lines.stat().st_size > 10_000
    refused = CliRunner().invoke(app, ["simulate", "--arm-plot", str(tmp_path / "arm.txt")])
    assert refused.exit_code == 2 and not (tmp_path / "arm.txt").exists()
