"""Reference motions: waypoints, Cartesian paths by IK, files; the sweep unchanged."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pinocchio as pin
import pytest
from same_run import assert_same_run
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario, load_scenario, scenario_hash
from cbfsweep.core.ik import ORIENTATION_TOL, POSITION_TOL
from cbfsweep.core.knot_path import KnotPath, waypoint_path
from cbfsweep.core.motion import Motion, build_motion
from cbfsweep.core.robot import Robot
from cbfsweep.core.scenario_file import scenario_toml
from cbfsweep.core.simulate import Simulator
from cbfsweep.core.trajectory import control_times, desired_joint_motion
from cbfsweep.exceptions import ConfigError

runner = CliRunner()
DOCS = Path(__file__).resolve().parent.parent / "docs"

#: The UR10's via points: the base turns and the elbow folds and opens again [rad].
VIA_T = [0.0, 2.0, 3.5, 6.0]
VIA_Q = [
    [0.0, -0.3, 0.3, 0.0, 1.57, 0.0],
    [0.6, -0.6, 0.9, 0.2, 1.57, 0.0],
    [1.2, -0.5, 0.4, 0.1, 1.40, 0.3],
    [1.6, -0.3, 0.3, 0.0, 1.57, 0.0],
]
WAYPOINTS = Scenario(motion={"kind": "waypoints", "t": VIA_T, "q": VIA_Q}, t_end=7.0)
#: Five tool positions in front of the UR10 [m].
POINTS = [[0.9, 0.6, 0.3], [0.5, 0.9, 0.3], [0.0, 1.1, 0.3], [-0.5, 0.9, 0.4], [-0.9, 0.6, 0.4]]
CARTESIAN = Scenario(
    motion={"kind": "cartesian", "t": [0.0, 2.0, 4.0, 6.0, 8.0], "points": POINTS}, t_end=9.0
)


def _jumps(motion: Motion, times: list[float], eps: float) -> tuple[float, float, float]:
    """Largest jump of q, q̇, q̈ from t − eps to t + eps over ``times``."""
    t = np.array(times)
    left, right = motion.at(t - eps), motion.at(t + eps)
    dq, dv, da = (float(np.abs(getattr(right, x) - getattr(left, x)).max()) for x in "qva")
    return dq, dv, da


def test_waypoint_segments_are_continuous_in_q_v_and_a(robot: Robot):
    motion = build_motion(WAYPOINTS, robot)
    for eps in (1e-4, 1e-5):
        dq, dv, da = _jumps(motion, VIA_T[1:-1], eps)
        # a jump shrinks with eps only where the function is continuous
        assert dq < 10 * eps and dv < 100 * eps and da < 1000 * eps, (eps, dq, dv, da)
    ref = motion.at(np.array(VIA_T))
    np.testing.assert_allclose(ref.q, VIA_Q, atol=1e-15)
    assert np.all(ref.v[[0, -1]] == 0.0) and np.all(ref.a[[0, -1]] == 0.0)  # at rest at both ends


def test_a_broken_segment_shows_as_a_jump():
    """The continuity test can fail: a first segment whose quintic term is 1 % off ends with
    another q, q̇ and q̈ than the second starts with."""

    class Broken(KnotPath):
        def coefficients(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            c3, c4, c5 = super().coefficients()
            c5 = c5.copy()
            c5[0] *= 1.01
            return c3, c4, c5

    path = waypoint_path(np.array(VIA_T), np.array(VIA_Q))
    fine = Motion("waypoints", 6.0, path, WAYPOINTS)
    broken = Motion("waypoints", 6.0, Broken(path.t, path.q, path.v, path.a), WAYPOINTS)
    assert max(_jumps(fine, [2.0], 1e-5)) < 1e-2
    dq, dv, da = _jumps(broken, [2.0], 1e-5)
    assert dq > 1e-4 and dv > 1e-3 and da > 1e-2, (dq, dv, da)


def _finite_difference_errors(motion: Motion, t: np.ndarray) -> tuple[float, float]:
    h = 1e-5
    plus, minus, ref = motion.at(t + h), motion.at(t - h), motion.at(t)
    fd_v = (plus.q - minus.q) / (2 * h)
    fd_a = (plus.v - minus.v) / (2 * h)
    return float(np.abs(fd_v - ref.v).max()), float(np.abs(fd_a - ref.a).max())


def _sweep_csv(path: Path, with_va: bool) -> Path:
    """Today's sweep at the control times up to t_move, as a motion file."""
    sc = Scenario()
    t = control_times(sc)
    t = t[t <= sc.t_move]
    ref = desired_joint_motion(sc, t)
    n = ref.q.shape[1]
    names = ["t", *(f"q_{i}" for i in range(1, n + 1))]
    columns = [t[:, None], ref.q]
    if with_va:
        names += [f"v_{i}" for i in range(1, n + 1)] + [f"a_{i}" for i in range(1, n + 1)]
        columns += [ref.v, ref.a]
    rows = np.hstack(columns)
    lines = [",".join(names)] + [",".join(repr(float(x)) for x in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("kind", ["waypoints", "cartesian", "file"])
def test_v_and_a_are_the_finite_differences_of_q(kind: str, robot: Robot, tmp_path: Path):
    if kind == "waypoints":
        scenario = WAYPOINTS
    elif kind == "cartesian":
        scenario = CARTESIAN
    else:
        csv = _sweep_csv(tmp_path / "sweep.csv", with_va=False)
        scenario = Scenario(motion={"kind": "file", "path": str(csv)})
    motion = build_motion(scenario, robot)
    assert motion.path is not None
    t = np.linspace(0.013, motion.duration - 0.013, 997)  # across segments, off the knots
    t = t[np.abs(t[:, None] - motion.path.t[None, :]).min(axis=1) > 1e-4]  # (q⃛ jumps there)
    err_v, err_a = _finite_difference_errors(motion, t)
    assert err_v < 1e-6 and err_a < 1e-4, (err_v, err_a)
    # and they are not trivially zero: the check could fail
    assert np.abs(motion.at(t).v).max() > 0.1 and np.abs(motion.at(t).a).max() > 0.05


def test_the_cartesian_ik_reaches_every_point_within_tolerance(robot: Robot):
    motion = build_motion(CARTESIAN, robot)
    reached = robot.positions(motion.at(np.array(CARTESIAN.motion.t)).q)
    error = np.linalg.norm(reached - np.array(POINTS), axis=1)
    assert error.max() <= POSITION_TOL, error
    np.testing.assert_allclose(motion.start, motion.at(np.array([0.0])).q[0])
    # between the points the tool stays near the straight line (chord error of the joint path)
    mid = robot.positions(motion.at(np.array([1.0, 3.0, 5.0, 7.0])).q)
    straight = 0.5 * (np.array(POINTS[:-1]) + np.array(POINTS[1:]))
    assert np.linalg.norm(mid - straight, axis=1).max() < 0.01


def test_the_cartesian_ik_reaches_orientations(robot: Robot):
    rpy = [[math.pi / 2, 0.0, math.pi / 2], [math.pi / 2, 0.2, 1.9], [1.3, 0.0, 2.2]]
    scenario = Scenario(
        motion={"kind": "cartesian", "t": [0.0, 3.0, 6.0], "points": POINTS[:3], "rpy": rpy},
        t_end=7.0,
    )
    motion = build_motion(scenario, robot)
    for t, p, angles in zip([0.0, 3.0, 6.0], POINTS[:3], rpy, strict=True):
        q = motion.at(np.array([t])).q[0]
        pin.framesForwardKinematics(robot.model, robot.data, q)
        placement = robot.data.oMf[robot.frame_id]
        assert np.linalg.norm(placement.translation - p) <= POSITION_TOL
        turn = pin.log3(pin.rpy.rpyToMatrix(*angles) @ placement.rotation.T)
        assert np.linalg.norm(turn) <= ORIENTATION_TOL


def test_an_unreachable_point_is_refused_in_one_line(robot: Robot):
    far = [POINTS[0], POINTS[1], [3.0, 0.0, 0.3]]  # 3 m from the base: the UR10 reaches 1.3 m
    scenario = Scenario(motion={"kind": "cartesian", "t": [0.0, 2.0, 4.0], "points": far})
    with pytest.raises(ConfigError) as info:
        build_motion(scenario, robot)
    message = str(info.value)
    assert "\n" not in message
    assert "out of reach" in message and "residual is" in message
    assert "the line from point 1 to 2, at [" in message
    first = Scenario(motion={"kind": "cartesian", "t": [0.0, 2.0], "points": far[::-2]})
    with pytest.raises(
        ConfigError, match=r"point 0 \(\[3, 0, 0.3\] m at t = 0 s\) is out of reach"
    ):
        build_motion(first, robot)


@pytest.mark.parametrize("with_va", [True, False], ids=["q-v-a", "q-only"])
def test_a_file_of_todays_sweep_gives_todays_run(
    with_va: bool, simulator: Simulator, tmp_path: Path
):
    csv = _sweep_csv(tmp_path / "sweep.csv", with_va)
    scenario = tmp_path / "file.toml"
    scenario.write_text('[scenario.motion]\nkind = "file"\npath = "sweep.csv"\n')
    from_file = Simulator(load_scenario(scenario))
    assert from_file.motion.duration == Scenario().t_move
    spec = RunSpec(0.2, 10.0, 10.0)
    today, replayed = simulator.run(spec).metrics, from_file.run(spec).metrics
    assert replayed.outcome == today.outcome == "good"
    assert replayed.end_error == pytest.approx(today.end_error, abs=1e-12)  # both ~1e-13 m
    for name in ("min_clearance", "ctrl_effort", "track_sep", "min_clearance_arm"):
        assert getattr(replayed, name) == pytest.approx(getattr(today, name), rel=1e-9), name
    assert csv.exists()


def _bad_file(tmp_path: Path, rows: list[list[float]], header: str) -> Path:
    csv = tmp_path / "bad.csv"
    csv.write_text(header + "\n" + "\n".join(",".join(map(repr, r)) for r in rows) + "\n")
    scenario = tmp_path / "bad.toml"
    scenario.write_text('[scenario.motion]\nkind = "file"\npath = "bad.csv"\n')
    return scenario


HEADER = "t,q_1,q_2,q_3,q_4,q_5,q_6"
Q0 = [0.0, -0.3, 0.3, 0.0, 1.57, 0.0]


@pytest.mark.parametrize(
    ("header", "rows", "message"),
    [
        (HEADER, [[0.0, *Q0], [2.0, *Q0], [1.0, *Q0]], "t must increase: t[2] = 1.0 s after 2.0 s"),
        (HEADER, [[0.5, *Q0], [2.0, *Q0]], "t must start at 0 s"),
        ("t,q_1,q_2,q_3", [[0.0, 0.0, 0.1, 0.2], [1.0, 0.0, 0.1, 0.2]], "3 joint columns"),
        (HEADER, [[0.0, *Q0], [1.0, 7.0, *Q0[1:]]], "beyond its upper position limit"),
        (HEADER, [[0.0, *Q0], [0.2, 1.5, *Q0[1:]]], "beyond its velocity limit"),
        (HEADER + ",v_1", [[0.0, *Q0, 0.0], [1.0, *Q0, 0.0]], "expected t, q_1..q_6"),
        (HEADER, [[0.0, *Q0], [1.0, *Q0[:5], math.nan]], "row 2, column q_6 is not a finite"),
        (HEADER, [[0.0, *Q0], [20.0, *Q0]], "after t_end"),
    ],
    ids=["not-monotonic", "late-start", "joint-count", "position", "velocity", "columns",
         "nan", "too-long"],
)  # fmt: skip
def test_a_bad_file_is_refused_by_simulate_in_one_line(
    header: str, rows: list[list[float]], message: str, tmp_path: Path
):
    scenario = _bad_file(tmp_path, rows, header)
    result = runner.invoke(app, ["simulate", "--scenario", str(scenario)])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.output


def test_the_default_scenario_keeps_its_hash():
    assert scenario_hash(Scenario()) == "d4016b9cc8fc1c9f"
    assert scenario_hash(Scenario(motion={"kind": "sweep"})) == "d4016b9cc8fc1c9f"
    assert "motion" not in Scenario().as_dict()
    assert scenario_hash(WAYPOINTS) != scenario_hash(Scenario(t_end=7.0, t_move=7.0))


def test_a_file_enters_the_hash_by_content_not_by_place(tmp_path: Path):
    _sweep_csv(tmp_path / "sweep.csv", with_va=False)
    toml = '[scenario.motion]\nkind = "file"\npath = "sweep.csv"\n'
    (tmp_path / "a.toml").write_text(toml)
    other = tmp_path / "elsewhere"
    other.mkdir()
    shutil.copy(tmp_path / "sweep.csv", other / "sweep.csv")
    (other / "b.toml").write_text(toml)
    here, there = load_scenario(tmp_path / "a.toml"), load_scenario(other / "b.toml")
    assert here.motion.path != there.motion.path
    assert scenario_hash(here) == scenario_hash(there)
    text = (other / "sweep.csv").read_text().replace("0.3,", "0.30000000001,", 1)
    (other / "sweep.csv").write_text(text)
    changed = load_scenario(other / "b.toml")
    assert scenario_hash(changed) != scenario_hash(here)
    with pytest.raises(ConfigError, match="changed since its scenario was read"):
        Simulator(there)  # the file no longer has the content its scenario recorded
    written = tmp_path / "written.toml"  # the TOML form reads back as the same scenario
    written.write_text(scenario_toml(here))
    assert load_scenario(written) == here


@pytest.mark.parametrize("kind", ["waypoints", "cartesian"])
def test_an_obstacle_placed_by_phase_sits_on_the_motion(kind: str, robot: Robot):
    base = WAYPOINTS if kind == "waypoints" else CARTESIAN
    scenario = base.replace(obstacle_phase=0.3)
    sim = Simulator(scenario, robot=robot)
    t_phase = 0.3 * sim.motion.duration
    expected = robot.position(sim.motion.at(np.array([t_phase])).q[0])
    np.testing.assert_array_equal(sim.obstacles(0.2)[0].centre, expected)
    moving = base.replace(
        obstacles=[{"phase": 0.5, "velocity": [0.0, 0.1, 0.0]}], obstacle_phase=0.5
    )
    assert Simulator(moving, robot=robot).obstacles(0.2)[0].t0 == 0.5 * sim.motion.duration
    np.testing.assert_array_equal(sim.plant.q0, sim.motion.start)


def test_motion_fields_are_validated():
    bad = [
        ({"kind": "spline"}, "kind must be one of"),
        ({"kind": "waypoints", "t": [0, 1]}, "needs q"),
        ({"kind": "waypoints", "t": [0, 1], "q": [[0.0], [1.0]], "points": [[0, 0, 0]]},
         "points does not go with"),
        ({"kind": "waypoints", "t": [0, 1, 1], "q": [[0.0]] * 3}, "t must increase"),
        ({"kind": "waypoints", "t": [0, 1], "q": [[0.0], [1.0, 2.0]]}, "equally long"),
        ({"kind": "cartesian", "t": [0, 1], "points": [[0, 0], [0, 0]]}, "3 numbers per row"),
        ({"kind": "cartesian", "t": [0, 1], "points": [[0, 0, 0]]}, "1 rows for 2 times"),
        ({"kind": "file", "path": "motion.txt"}, "a motion file is"),
        ({"kind": "file", "path": "/no/such/motion.csv"}, "no such file"),
    ]  # fmt: skip
    for motion, message in bad:
        with pytest.raises(ConfigError, match=message):
            Scenario(motion=motion)
    with pytest.raises(ConfigError, match="t_move belongs to the sweep motion"):
        WAYPOINTS.replace(t_move=5.0)
    with pytest.raises(ConfigError, match="q0 differs from the first waypoint"):
        WAYPOINTS.replace(q0=[0.1] * 6)
    with pytest.raises(ConfigError, match=r"at least the motion's end \(6.0 s\)"):
        WAYPOINTS.replace(t_end=5.0)


def test_a_parquet_file_is_the_csv_motion(robot: Robot, tmp_path: Path):
    csv = _sweep_csv(tmp_path / "sweep.csv", with_va=False)
    parquet = tmp_path / "sweep.parquet"
    pd.read_csv(csv).to_parquet(parquet)
    from_csv = build_motion(Scenario(motion={"kind": "file", "path": str(csv)}), robot)
    from_parquet = build_motion(Scenario(motion={"kind": "file", "path": str(parquet)}), robot)
    t = np.linspace(0.0, 12.0, 1201)
    for x in "qva":
        np.testing.assert_array_equal(getattr(from_parquet.at(t), x), getattr(from_csv.at(t), x))


@pytest.mark.parametrize("example", sorted((DOCS / "motions").glob("*.toml")), ids=lambda p: p.stem)
def test_the_documented_examples_build(example: Path):
    """Each example of docs/motions builds its motion (the IK, the file) and passes the checks."""
    sim = Simulator(load_scenario(example))
    assert sim.motion.kind[:4] in example.stem and sim.motion.duration < sim.scenario.t_end
    assert sim.check(RunSpec(0.1, 10.0, 10.0)) is None  # the start pose is clear of the obstacle


def test_a_time_scale_stretches_the_motion(robot: Robot):
    stretched = {**WAYPOINTS.motion.as_dict(), "time_scale": 1.5}
    slow = build_motion(WAYPOINTS.replace(motion=stretched, t_end=9.0), robot)
    fast = build_motion(WAYPOINTS, robot)
    t = np.linspace(0.0, 6.0, 61)
    np.testing.assert_allclose(slow.at(1.5 * t).q, fast.at(t).q, atol=1e-12)
    np.testing.assert_allclose(slow.at(1.5 * t).v, fast.at(t).v / 1.5, atol=1e-12)
    np.testing.assert_allclose(slow.at(1.5 * t).a, fast.at(t).a / 1.5**2, atol=1e-12)
    assert slow.duration == 9.0
    with pytest.raises(ConfigError, match="time_scale does not go with kind = 'sweep'"):
        Scenario(motion={"kind": "sweep", "time_scale": 2.0})


def test_a_family_sweeps_the_motion_time_scale(tmp_path: Path):
    from cbfsweep.pipeline.grids import load_grid, scenario_points
    from cbfsweep.pipeline.scenario_features import scenario_feature_values, unlearned_differences

    grid = tmp_path / "family.toml"
    grid.write_text(
        "[grid]\nr_o = [0.1]\nk1 = [10]\nk2 = [10]\n"
        "[grid.scenario]\nmotion_time_scale = [1.0, 1.2]\n"
        + scenario_toml(WAYPOINTS.replace(t_end=8.0))
    )
    points = scenario_points(load_grid(str(grid)), load_scenario(grid))
    assert [p.features for p in points] == [{"motion_time_scale": 1.0}, {"motion_time_scale": 1.2}]
    assert points[0].scenario == WAYPOINTS.replace(t_end=8.0)  # 1 is the base scenario itself
    assert points[1].scenario.motion.end_time == pytest.approx(7.2)
    assert scenario_feature_values(points[1].scenario, ["motion_time_scale"]) == {
        "motion_time_scale": 1.2
    }
    first, second = points[0].scenario, points[1].scenario
    assert unlearned_differences(second, first, ["motion_time_scale"]) == {}
    assert "motion" in unlearned_differences(second, first, [])


def test_a_waypoint_run_is_the_same_on_both_engines():
    """The kernel takes the motion as arrays per control step: it and the reference loop
    simulate the same run, from the first waypoint (not q0)."""
    spec = RunSpec(0.2, 10.0, 10.0)
    kernel = Simulator(WAYPOINTS, engine="kernel").run(spec)
    reference = Simulator(WAYPOINTS, engine="reference").run(spec)
    assert_same_run(kernel, reference)
    np.testing.assert_array_equal(kernel.trajectory[0, 1:7], VIA_Q[0])
    assert kernel.metrics.outcome == "good" and kernel.metrics.qp_active_fraction > 0.0


def test_a_joint_count_other_than_the_robots_is_refused(robot: Robot):
    nine = Scenario(motion={"kind": "waypoints", "t": [0.0, 1.0], "q": [[0.0] * 9, [0.1] * 9]})
    with pytest.raises(ConfigError, match="9 joint values per point; the robot has 6 joints"):
        build_motion(nine, robot)


@pytest.mark.slow  # about 3 s: three spline fits of a 100 Hz recording
def test_a_noisy_recording_is_smoothed(robot: Robot, tmp_path: Path):
    """0.1 mrad of noise on 100 Hz samples of today's sweep: the interpolating spline's q̈ is
    off by rad/s², the smoothing spline's (λ by generalised cross-validation) by far less."""
    sc = Scenario()
    t = np.arange(1001) * 0.01
    truth = desired_joint_motion(sc, t)
    noisy = truth.q + np.random.default_rng(7).normal(scale=1e-4, size=truth.q.shape)
    names = ["t", *(f"q_{i}" for i in range(1, 7))]
    frame = pd.DataFrame(np.column_stack([t, noisy]), columns=names)
    frame.to_csv(tmp_path / "noisy.csv", index=False)
    errors = {}
    for smoothing in (None, "gcv", 1e-3):
        motion = {"kind": "file", "path": str(tmp_path / "noisy.csv"), "smoothing": smoothing}
        built = build_motion(Scenario(motion=motion), robot)
        errors[smoothing] = np.abs(built.at(t[1:-1]).a - truth.a[1:-1]).max()
        if smoothing is not None:  # the smoothed q replaces the rows' q, near the truth
            assert np.abs(built.at(t).q - truth.q).max() < 3e-4
    assert errors[None] > 1.0 and errors["gcv"] < 0.05 and errors[1e-3] < 0.05, errors
    with pytest.raises(ConfigError, match="smoothing must be a number"):
        Scenario(motion={"kind": "file", "path": str(tmp_path / "noisy.csv"), "smoothing": "x"})
