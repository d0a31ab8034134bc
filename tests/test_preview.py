"""``cbfsweep preview``: the closest approach, the start clearance, the warnings, the figure."""

from __future__ import annotations

import contextlib
import io
import json
import math
import struct
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pinocchio as pin
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app, main
from cbfsweep.core.config import ObstacleSpec, RunSpec, Scenario, load_scenario
from cbfsweep.core.robot import Robot
from cbfsweep.core.simulate import Simulator
from cbfsweep.core.trajectory import desired_joint_motion
from cbfsweep.exceptions import ScenarioError
from cbfsweep.pipeline.preview import (
    FAR_MARGIN,
    NEAR_START,
    ObstaclePreview,
    file_radius,
    nearest_radius,
    preview_scenario,
)
from cbfsweep.render.report import build_report
from cbfsweep.render.report_preview import SETUP_FIGURE, setup_caption, setup_radius
from cbfsweep.results.store import Store

runner = CliRunner()

#: Three obstacles besides the swept one: off the path at a phase, fixed, and moving.
MIXED = Scenario(
    robot="ur10",
    bodies="arm",
    obstacles=(
        ObstacleSpec(phase=0.3, offset=(0.1, -0.2, 0.15)),
        ObstacleSpec(radius=0.1, centre=(0.5, 0.8, 0.4)),
        ObstacleSpec(radius=0.12, centre=(0.9, -0.6, 0.25), velocity=(-0.05, 0.15, 0.0)),
        ObstacleSpec(radius=0.08, phase=0.7, offset=(0.0, 0.1, 0.2), velocity=(0.03, 0.0, -0.02)),
    ),
)


def _dense_path(scenario: Scenario, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Times [s], shape (n,), over [0, t_end] and the tool points there by Pinocchio's FK."""
    robot = Robot(scenario)
    t = np.linspace(0.0, scenario.t_end, n)
    qs = desired_joint_motion(scenario, t).q
    points = np.empty((n, 3))
    for k, q in enumerate(qs):
        pin.framesForwardKinematics(robot.model, robot.data, q)
        points[k] = robot.data.oMf[robot.frame_id].translation
    return t, points


def _centres(scenario: Scenario, spec: ObstacleSpec, t: np.ndarray) -> np.ndarray:
    """c(t) from the spec alone (docs/scenario.md): at ``centre`` at t = 0, or at the tool point
    of phase · t_move plus offset at that time; then at its constant velocity."""
    if spec.centre is not None:
        c0, t0 = np.asarray(spec.centre), 0.0
    else:
        assert spec.phase is not None
        t0 = spec.phase * scenario.t_move
        robot = Robot(scenario)
        q = desired_joint_motion(scenario, np.array([t0])).q[0]
        c0 = robot.position(q) + np.asarray(spec.offset)
    return c0 + np.outer(t - t0, spec.velocity)


def test_the_closest_approach_is_the_brute_force_minimum_over_a_dense_path():
    preview = preview_scenario(MIXED, r_o=0.15)
    t, points = _dense_path(MIXED, 240_001)  # every 50 µs, 20 times the control step
    for spec, found in zip(MIXED.obstacle_specs(), preview.obstacles, strict=True):
        gaps = np.linalg.norm(points - _centres(MIXED, spec, t), axis=1)
        k = int(np.argmin(gaps))
        assert found.approach_distance <= gaps[k] + 1e-12  # refined below the samples
        assert gaps[k] - found.approach_distance < 1e-6
        assert abs(found.approach_time - t[k]) < 1e-3
        point = points[k]
        assert np.linalg.norm(np.asarray(found.approach_point) - point) < 1e-3


@pytest.mark.parametrize("phase", [0.0, 0.25, 0.5, 0.8, 1.0])
def test_an_obstacle_placed_at_a_phase_sits_on_the_path_there(phase: float):
    """Offset 0: the centre is the path point of phase · t_move, so d = 0 there (static or
    moving) and the tool sphere's clearance to the obstacle there is −(r_j + r_ee). The motion
    starts and ends at rest, so at phase 0 and 1 the tool stays within 1e-12 m of the point for
    a while (the quintic's 10 x³) and the time is held more loosely there."""
    scenario = Scenario(
        obstacles=(
            ObstacleSpec(phase=phase),
            ObstacleSpec(radius=0.1, phase=phase, velocity=(0.2, -0.1, 0.05)),
        )
    )
    preview = preview_scenario(scenario, r_o=0.3)
    for o in preview.obstacles:
        assert o.approach_distance <= 1e-12
        at_rest = phase in (0.0, 1.0)
        assert o.approach_time == pytest.approx(
            phase * scenario.t_move, abs=1e-3 if at_rest else 1e-6
        )
        clearance = o.approach_distance - o.radius - scenario.r_ee
        assert clearance == pytest.approx(-(o.radius + scenario.r_ee), abs=1e-12)


@pytest.mark.parametrize("height", [0.05, -0.2, 0.4])
def test_a_vertical_offset_from_the_paper_s_horizontal_arc_is_the_closest_approach(height):
    """The paper's base joint turns the tool on a horizontal circle about the base's axis, so a
    centre ``height`` above the path point of its phase is closest to it there, at |height|."""
    scenario = Scenario(obstacle_phase=0.4, obstacle_offset=(0.0, 0.0, height))
    (o,) = preview_scenario(scenario).obstacles
    assert o.approach_distance == pytest.approx(abs(height), abs=1e-12)
    assert o.approach_time == pytest.approx(0.4 * scenario.t_move, abs=1e-6)


def _one_step(scenario: Scenario, obstacle: ObstaclePreview) -> Scenario:
    """The same start pose over one control step, with ``obstacle`` alone as obstacle 0, held
    at its centre at t = 0 (a run's metrics take the minimum over both states of the step, and
    a shorter motion would move a phase obstacle)."""
    spec = ObstacleSpec(centre=obstacle.centre)
    return scenario.replace(
        obstacle_phase=0.5,
        obstacle_offset=(0.0, 0.0, 0.0),
        obstacles=[spec.as_dict()],
        t_move=scenario.dt,
        t_end=scenario.dt,
    )


@pytest.mark.parametrize("scenario", [Scenario(), MIXED], ids=["paper", "whole arm, moving"])
def test_the_start_clearance_is_the_first_step_of_simulate(scenario: Scenario):
    """Each obstacle's start clearances are those a run sees at its first step: a run of one
    step (q stays q0: the motion starts at rest) with that obstacle alone, of its radius."""
    preview = preview_scenario(scenario, r_o=0.15)
    for o in preview.obstacles:
        sim = Simulator(_one_step(scenario, o), engine="reference")
        m = sim.run_batch([RunSpec(o.radius, 10.0, 10.0)])[0].metrics
        assert m.min_clearance == pytest.approx(o.start_clearance, abs=1e-12)
        if scenario.bodies == "ee":
            assert o.start_clearance_arm is None and o.start_closest_body is None
            continue
        assert m.min_clearance_arm == pytest.approx(o.start_clearance_arm, abs=1e-12)
        assert m.closest_body == o.start_closest_body


def test_the_paper_scenario_gives_no_warning():
    assert preview_scenario(Scenario()).warnings == []
    assert preview_scenario(Scenario(robot="ur10", bodies="arm"), 0.6).warnings == []


def test_a_far_obstacle_is_said_to_teach_the_sweep_nothing():
    scenario = Scenario(
        obstacles=(ObstacleSpec(phase=0.5), ObstacleSpec(radius=0.1, centre=(0.0, 0.0, 3.0)))
    )
    preview = preview_scenario(scenario)
    assert preview.obstacles[0].warnings == ()
    (warning,) = preview.obstacles[1].warnings
    assert "obstacle 1 never comes within" in warning and "learn nothing" in warning
    assert preview.obstacles[1].approach_distance > 0.1 + FAR_MARGIN
    lifted = preview_scenario(Scenario(obstacle_offset=(0.0, 0.0, 0.2 + FAR_MARGIN + 0.01)))
    near_enough = preview_scenario(Scenario(obstacle_offset=(0.0, 0.0, 0.2 + FAR_MARGIN - 0.01)))
    assert len(lifted.warnings) == 1 and near_enough.warnings == []


@pytest.mark.parametrize("bodies", ["ee", "arm"])
@pytest.mark.parametrize(
    ("gap", "r_pad"), [(0.03, 0.05), (0.045, 0.05), (0.06, 0.05), (0.03, 0.02)]
)
def test_a_start_pose_within_5_cm_is_said(gap: float, r_pad: float, bodies: str):
    """An obstacle ``gap`` beyond the tool sphere at q0 (outwards, along x): said below 5 cm,
    and at most r_pad the warning says that every run is refused, as the simulator does. With
    the arm protected the tool sphere is the closest body (the wrist's spheres are farther),
    said once."""
    start = preview_scenario(Scenario()).path[0]
    r_ee, r = Scenario().r_ee, 0.1
    centre = start + np.array([r_ee + r + gap, 0.0, 0.0])
    scenario = Scenario(
        robot="ur10",
        bodies=bodies,
        r_pad=r_pad,
        obstacles=(
            ObstacleSpec(phase=0.5),
            ObstacleSpec(radius=r, centre=(float(centre[0]), float(centre[1]), float(centre[2]))),
        ),
    )
    o = preview_scenario(scenario).obstacles[1]
    assert o.start_clearance == pytest.approx(gap, abs=1e-12)
    if bodies == "arm":
        assert o.start_closest_body == "tool0" and o.start_clearance_arm == o.start_clearance
    if gap >= NEAR_START:
        assert o.warnings == ()
        return
    (warning,) = o.warnings
    assert "within 5 cm of obstacle 1" in warning and "tool sphere" in warning
    refused = "every run is refused" in warning
    assert refused == (gap <= r_pad)
    try:
        Simulator(scenario).check(RunSpec(0.2, 1.0, 1.0))
    except ScenarioError as exc:
        assert refused and "already contains the start pose" in str(exc)
    else:
        assert not refused


def test_a_protected_body_near_the_start_is_said_by_name():
    base = Scenario(robot="ur10", bodies="arm")
    sim = Simulator(base)
    q0 = np.asarray(base.q0)
    elbow = next(b for b in sim.bodies if b.name.startswith("forearm_link"))
    (centre,) = sim.robot.frame_positions(q0, [elbow.frame_id])
    place = np.asarray(centre) + np.array([0.0, 0.0, elbow.radius + 0.1 + 0.02])
    scenario = base.replace(
        obstacles=[
            {"phase": 0.5},
            {"radius": 0.1, "centre": [float(x) for x in place]},
        ]
    )
    o = preview_scenario(scenario).obstacles[1]
    assert o.start_clearance_arm is not None and o.start_clearance_arm <= 0.02 + 1e-12
    assert o.start_clearance > NEAR_START  # the tool is far: only the body is said
    (warning,) = [w for w in o.warnings if "start pose" in w]  # it is far from the path too
    assert f"body {o.start_closest_body}" in warning and "tool sphere" not in warning


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"
    width, height = struct.unpack(">II", head[16:24])
    return width, height


@pytest.mark.slow  # about 2-3 s: matplotlib's import and the figure
def test_the_command_writes_the_figure_and_prints_the_numbers(tmp_path: Path):
    out = tmp_path / "setup.png"
    result = runner.invoke(app, ["preview", "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    width, height = _png_size(out)
    assert 800 <= width <= 4000 and 600 <= height <= 4000
    assert out.stat().st_size > 20_000  # lines and discs, not an empty canvas
    payload = json.loads(result.stdout)
    (o,) = payload["obstacles"]
    expected = preview_scenario(Scenario()).obstacles[0]
    assert o["start_clearance"] == expected.start_clearance
    assert o["approach_distance"] == expected.approach_distance
    assert o["approach_time"] == expected.approach_time
    assert payload["warnings"] == [] and payload["r_o"] == 0.2


@pytest.mark.slow  # about 3 s: the whole arm's spheres, drawn
def test_the_command_prints_a_table_and_the_warnings(tmp_path: Path):
    toml = tmp_path / "far.toml"
    toml.write_text(
        "[scenario]\nrobot = 'ur10'\nbodies = 'arm'\n"
        "[[scenario.obstacles]]\nphase = 0.5\n"
        "[[scenario.obstacles]]\nradius = 0.1\ncentre = [0.0, 0.0, 3.0]\n"
    )
    out = tmp_path / "far.png"
    result = runner.invoke(app, ["preview", "--scenario", str(toml), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "closest approach" in result.stdout and "closest body" in result.stdout
    assert "warning: obstacle 1 never comes within" in " ".join(result.stdout.split())
    assert out.is_file()


def run_main(args: list[str]) -> tuple[int, str]:
    """(exit code, stderr) of the console script's ``main`` on ``args``."""
    err, saved = io.StringIO(), sys.argv
    sys.argv = ["cbfsweep", *args]
    try:
        with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as exit_info:
            main()
    finally:
        sys.argv = saved
    code = exit_info.value.code
    return (code if isinstance(code, int) else 1), err.getvalue()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "missing.toml"], "missing.toml: no such file"),
        (["--r-o", "0"], "--r-o must be a positive radius [m], got 0.0"),
        (["--r-o", "-0.3"], "--r-o must be a positive radius [m]"),
        (["--r-o", "nan"], "Invalid value for '--r-o'"),
        (["--r-o", "abc"], "Invalid value for '--r-o'"),
    ],
)
def test_bad_input_gives_one_line_and_exit_2(tmp_path: Path, args: list[str], message: str):
    out = tmp_path / "setup.png"
    code, err = run_main(["preview", "--out", str(out), *args])
    lines = err.splitlines()
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith("cbfsweep: error: ") and message in lines[0], lines[0]
    assert not out.exists()


def test_a_radius_is_checked_before_the_robot_is_built():
    with pytest.raises(Exception, match="r_o must be a positive radius"):
        preview_scenario(Scenario(urdf="/no/such.urdf"), r_o=-1.0)
    assert math.isfinite(preview_scenario(Scenario(), r_o=1e-3).obstacles[0].start_clearance)


def test_the_report_s_setup_radius_is_the_stored_one_nearest_0_2_m():
    runs = pd.DataFrame({"r_o": [0.05, 0.6, 0.12, 0.25, 0.6]})
    assert setup_radius(runs) == 0.25
    assert setup_radius(pd.DataFrame({"r_o": [0.5, 0.6]})) == 0.5


def test_the_report_opens_with_the_setup_figure_of_its_scenario(smoke_db: Path, tmp_path: Path):
    out = tmp_path / "report"
    with Store.open(smoke_db) as store:
        report = build_report(store, out)
        r_o = setup_radius(store.runs_frame())
    first = report.figures[0]
    assert first.file == SETUP_FIGURE and _png_size(out / SETUP_FIGURE)[0] >= 800
    expected = preview_scenario(Scenario(), r_o)
    assert first.caption == setup_caption(expected)
    assert f"{expected.obstacles[0].approach_distance:.3f} m of the path" in first.caption
    markdown = (out / "report.md").read_text()
    assert markdown.index(f"]({SETUP_FIGURE})") < markdown.index("](fig1_fixed_gains.png)")


def test_without_a_radius_a_file_s_grid_radius_nearest_0_2_m_is_shown(tmp_path: Path):
    toml = tmp_path / "grid.toml"
    toml.write_text(
        "[grid]\nr_o = [0.1, 0.26, 0.6]\nk1 = [1]\nk2 = [1]\n[scenario]\nt_end = 12.0\n"
    )
    plain = tmp_path / "plain.toml"
    plain.write_text("[scenario]\nt_end = 12.0\n")
    assert (file_radius(toml), file_radius(plain), file_radius(None)) == (0.26, 0.2, 0.2)
    assert nearest_radius([0.6, 0.05, 0.12]) == 0.12


def test_the_example_of_cli_md_is_what_the_preview_gives():
    """docs/cli.md shows the table of ``docs/grids/three_obstacles.toml``: its numbers."""
    docs = Path(__file__).resolve().parents[1] / "docs"
    path = docs / "grids" / "three_obstacles.toml"
    text = (docs / "cli.md").read_text().split("## `cbfsweep preview`")[1].split("\n## ")[0]
    preview = preview_scenario(load_scenario(path), file_radius(path))
    rows = [line for line in text.splitlines() if line.startswith("│")]
    assert len(rows) == 1 + len(preview.obstacles)  # the paper's row, then the example's
    (paper,) = preview_scenario(Scenario()).obstacles
    cells = [cell.strip() for cell in rows[0].strip("│").split("│")]
    assert cells[2:] == [
        f"{paper.start_clearance:.4f}",
        f"{paper.approach_distance:.4f}",
        f"{paper.approach_time:.3f}",
        f"{paper.approach_distance - paper.radius:.4f}",
    ]
    for o, row in zip(preview.obstacles, rows[1:], strict=True):
        cells = [cell.strip() for cell in row.strip("│").split("│")]
        assert cells[2] == f"{o.start_clearance:.4f}"
        assert cells[3].startswith(f"{o.start_clearance_arm:.4f} ({o.start_closest_body})")
        assert cells[4:] == [
            f"{o.approach_distance:.4f}",
            f"{o.approach_time:.3f}",
            f"{o.approach_distance - o.radius:.4f}",
        ]
