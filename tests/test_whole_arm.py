"""Whole-arm, multi-obstacle and moving-obstacle barriers, and arms other than the UR10.

The barrier formulas are checked by finite differences along a real motion of the arm (with
a moving obstacle), the multi-row QP by its KKT conditions and against a second solver, and
whole runs by what they must guarantee.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cbfsweep.core.barriers import MovingSphere, SphereBarriers
from cbfsweep.core.body_frames import body_frames
from cbfsweep.core.cbf import QpStatus, SafetyFilter, build_qp_rows
from cbfsweep.core.config import (
    BodySpec,
    ObstacleSpec,
    RunSpec,
    Scenario,
    run_id,
    scenario_from_dict,
    scenario_hash,
)
from cbfsweep.core.robot import Robot
from cbfsweep.core.simulate import Simulator
from cbfsweep.exceptions import ConfigError, ScenarioError

PANDA_Q0 = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, 0.0, 0.0)


def test_the_default_scenario_keeps_its_hash():
    """New fields at their defaults are left out of the hash: stored paper runs stay found."""
    assert scenario_hash(Scenario()) == "d4016b9cc8fc1c9f"
    assert "bodies" not in Scenario().as_dict() and "obstacles" not in Scenario().as_dict()
    assert scenario_hash(Scenario(bodies="arm")) != scenario_hash(Scenario())


def test_obstacles_and_bodies_round_trip_through_dicts():
    sc = scenario_from_dict(
        {
            "bodies": [{"frame": "forearm_link", "offset": [0.1, 0, 0], "radius": 0.08}],
            "obstacles": [
                {"phase": 0.5},
                {"radius": 0.1, "centre": [0.5, 0.5, 0.3], "velocity": [0, -0.2, 0]},
            ],
            "locked_joints": ["wrist_3_joint"],
        }
    )
    assert sc.obstacles[1].moving and not sc.obstacles[0].moving
    assert scenario_from_dict(sc.as_dict()) == sc


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"obstacles": [{"phase": 0.5, "radius": 0.2}]}, "obstacle 0 is the swept one"),
        ({"obstacles": [{"phase": 0.5}, {"phase": 0.2}]}, "obstacle 1 needs a radius"),
        ({"obstacles": [{"centre": [1, 0, 0], "phase": 0.2}]}, "exactly one of centre"),
        ({"obstacles": [{"phase": 0.5, "velocity": [1, 0]}]}, "3 components"),
        ({"obstacles": [{"phase": 0.5, "speed": 1}]}, "unknown key"),
        ({"obstacles": [{"phase": 0.5}], "obstacle_phase": 0.3}, "give obstacle 0 there"),
        ({"bodies": "everything"}, "bodies must be one of"),
        ({"bodies": [{"frame": "tool0", "radius": -1}]}, "must be positive"),
        ({"locked_joints": ["a", "a"]}, "twice"),
        ({"robot": "kuka"}, "robot must be one of"),
    ],
)
def test_bad_obstacles_and_bodies_are_refused(values, message):
    with pytest.raises(ConfigError, match=message):
        scenario_from_dict(values)


def _motion(robot: Robot, q0, v0, a, t):
    q = q0 + v0 * t + 0.5 * a * t * t
    return q, v0 + a * t


def test_barrier_rows_match_finite_differences_with_a_moving_obstacle(robot: Robot):
    """ḣ and ḧ_nom of every pair against central differences of h along q(t) with q̈ = a,
    an offset body sphere and an obstacle moving at constant velocity."""
    rng = np.random.default_rng(7)
    scenario = Scenario(bodies=(BodySpec("forearm_link", (0.2, 0.03, -0.05), 0.08),))
    sim = Simulator(scenario, robot=Robot(scenario))
    bodies = sim.bodies
    model, data = sim.robot.model, sim.robot.model.createData()
    obstacles = [
        MovingSphere((0.6, 0.3, 0.4), 0.2),
        MovingSphere((0.5, -0.4, 0.3), 0.1, velocity=(0.3, -0.2, 0.1), t0=0.4),
    ]
    barriers = SphereBarriers([b.radius for b in bodies], obstacles, 0.05, 3.0, 4.0)
    q0 = np.array(Scenario().q0) + rng.normal(scale=0.2, size=6)
    v0, a = rng.normal(size=6), rng.normal(size=6)
    ids = [b.frame_id for b in bodies]

    def terms(t: float):
        q, v = _motion(sim.robot, q0, v0, a, t)
        pin.forwardKinematics(model, data, q, v, a)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        world = pin.LOCAL_WORLD_ALIGNED
        p = [tuple(data.oMf[i].translation) for i in ids]
        J = [pin.getFrameJacobian(model, data, i, world)[:3] for i in ids]
        p_dot = [tuple(J_i @ v) for J_i in J]
        p_ddot = [
            tuple(pin.getFrameClassicalAcceleration(model, data, i, world).linear) for i in ids
        ]
        return barriers.rows(t, p, p_dot, p_ddot, [(0.0, 0.0, 0.0)] * len(p))

    t, eps = 0.3, 1e-5
    mid, before, after = terms(t), terms(t - eps), terms(t + eps)
    assert len(mid.h) == 4
    for k in range(4):
        h_dot_fd = (after.h[k] - before.h[k]) / (2 * eps)
        h_ddot_fd = (after.h_dot[k] - before.h_dot[k]) / (2 * eps)
        h_ddot = mid.b[k] - 4.0 * mid.h_dot[k] - 3.0 * mid.h[k]  # b = ḧ + κ2 ḣ + κ1 h
        assert mid.h_dot[k] == pytest.approx(h_dot_fd, rel=1e-6, abs=1e-7)
        assert h_ddot == pytest.approx(h_ddot_fd, rel=1e-5, abs=1e-6)


def test_the_body_jacobian_is_the_derivative_of_its_position(robot: Robot):
    scenario = Scenario(bodies=(BodySpec("upper_arm_link", (0.3, 0.0, 0.1), 0.1),))
    sim = Simulator(scenario, robot=Robot(scenario))
    body = sim.bodies[1]
    model, data = sim.robot.model, sim.robot.model.createData()
    q = np.array(Scenario().q0) + 0.1
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J = pin.getFrameJacobian(model, data, body.frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
    eps = 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = eps
        plus = np.array(sim.robot.frame_positions(q + dq, [body.frame_id])[0])
        minus = np.array(sim.robot.frame_positions(q - dq, [body.frame_id])[0])
        assert np.allclose((plus - minus) / (2 * eps), J[:, j], atol=1e-7)


def _kkt_residual(A, b, locked, x):
    """Largest violation of the KKT conditions of min |x|² s.t. A x ≤ b, x[locked] = 0."""
    n = A.shape[1]
    free = [i for i in range(n) if i not in locked]
    active = np.flatnonzero(A @ x >= b - 1e-6)  # an interior-point solver stops just inside
    # stationarity on the free joints: 2 x_f + A_f,activeᵀ λ = 0 with λ ≥ 0 (least squares)
    if len(active):
        lam, *_ = np.linalg.lstsq(A[np.ix_(active, free)].T, -2 * x[free], rcond=None)
        stationarity = np.abs(2 * x[free] + A[np.ix_(active, free)].T @ lam).max()
        dual = max(0.0, -lam.min())
    else:
        stationarity, dual = np.abs(x[free]).max(), 0.0
    primal = max(0.0, (A @ x - b).max())
    return max(stationarity, dual, primal, np.abs(x[list(locked)]).max() if locked else 0.0)


@pytest.mark.parametrize("solver", ["closed-form", "clarabel"])
def test_multi_row_qp_meets_kkt_and_agrees_between_solvers(solver):
    rng = np.random.default_rng(3)
    locked = (3, 4, 5)
    for _ in range(200):
        m = int(rng.integers(2, 6))
        A = rng.normal(size=(m, 6))
        b = rng.normal(size=m)
        x, status = SafetyFilter(6, locked, solver).solve_rows(A, b, np.zeros(6))
        if status == QpStatus.FAILED:
            continue
        assert _kkt_residual(A, b, locked, x) < 1e-6
        reference, _ = SafetyFilter(6, locked, "daqp").solve_rows(A, b, np.zeros(6))
        assert np.allclose(x, reference, rtol=1e-6, atol=1e-6)


def test_one_violated_row_uses_the_exact_closed_form_only_when_the_others_hold():
    qp = SafetyFilter(6, (), "closed-form")
    A = np.array([[1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0]])
    x, status = qp.solve_rows(A, np.array([-2.0, 5.0]), np.zeros(6))
    assert status == QpStatus.ACTIVE and np.allclose(x, [-2, 0, 0, 0, 0, 0])
    # the closed-form step of row 0 would violate row 1: the QP decides
    A2 = np.array([[1.0, 1.0, 0, 0, 0, 0], [-1.0, 0, 0, 0, 0, 0]])
    x2, _ = qp.solve_rows(A2, np.array([-2.0, 0.5]), np.zeros(6))
    assert (A2 @ x2 <= np.array([-2.0, 0.5]) + 1e-8).all()
    assert _kkt_residual(A2, np.array([-2.0, 0.5]), (), x2) < 1e-8
    qp_struct = build_qp_rows(A2, np.array([-2.0, 0.5]), (5,))
    assert qp_struct.G.shape == (2, 6) and qp_struct.A_eq is not None


def test_ur_locks_its_wrists_and_the_panda_its_fingers_by_name():
    assert Simulator(Scenario()).locked == (3, 4, 5)
    assert Simulator(Scenario(locked_joints=("elbow_joint",))).locked == (2,)
    assert Simulator(Scenario(wrist_lock=False)).locked == ()
    with pytest.raises(ScenarioError, match="not among the robot's joints"):
        Simulator(Scenario(locked_joints=("knee",)))
    panda = Scenario(robot="panda", q0=PANDA_Q0, frame="panda_hand")
    assert Simulator(panda).locked == (7, 8)  # the fingers are not part of the arm
    assert Simulator(panda.replace(locked_joints=[])).locked == ()


def test_arm_mode_protects_more_than_the_end_effector():
    sim = Simulator(Scenario(bodies="arm"))
    assert sim.bodies[0].is_end_effector and len(sim.bodies) > 3
    assert len(body_frames(sim.robot, Scenario())) == 1


def test_a_whole_arm_run_with_conservative_gains_keeps_every_sphere_and_mesh_clear():
    """At r_o = 0.6 m the paper's end-effector filter lets the upper arm's mesh into the
    obstacle; with bodies = "arm" and conservative gains no sphere and no mesh touches it."""
    spec = RunSpec(0.6, 15.0, 5.0)  # a good run of the paper sweep (tests/data/paper_cells)
    ee = Simulator(Scenario()).run(spec).metrics
    arm = Simulator(Scenario(bodies="arm")).run(spec).metrics
    assert ee.min_clearance_mesh < 0.0  # the paper's filter: the arm enters the obstacle
    assert not arm.collided_arm and arm.min_clearance_arm >= 0.0
    assert arm.min_clearance_mesh >= arm.min_clearance_arm  # the spheres cover the meshes


def test_a_panda_simulates_with_its_own_columns():
    """The Panda's 9 joints give its columns. The obstacle is set 1 m above the path: with it
    on the path the closed-form filter drives the light finger joints apart until the state
    diverges (every gain tried; a known limitation, docs/scenario.md), which the loop reports
    as not finite."""
    panda = Scenario(
        robot="panda",
        q0=PANDA_Q0,
        frame="panda_hand",
        t_end=2.0,
        t_move=1.5,
        obstacle_offset=(0.0, 0.0, 1.0),
    )
    result = Simulator(panda).run(RunSpec(0.1, 10.0, 10.0))
    assert result.trajectory.shape[1] == len(result.columns) == 1 + 4 * 9 + 7
    assert result.columns[1:10] == tuple(f"q_{i}" for i in range(9))
    assert result.metrics.finite and result.metrics.max_velocity_ratio < 2.0


def test_moving_obstacle_moves_and_the_filter_still_avoids_it():
    """An obstacle crossing the path at the time the arm passes: conservative gains keep the
    end-effector sphere out of it at every step."""
    crossing = Scenario(
        obstacles=(ObstacleSpec(phase=0.5, offset=(0.0, 0.4, 0.0), velocity=(0.0, -0.1, 0.0)),)
    )
    sim = Simulator(crossing)
    obstacle = sim.obstacles(0.15)[0]
    assert obstacle.moving and obstacle.centre_at(obstacle.t0 + 1.0)[1] == pytest.approx(
        obstacle.centre[1] - 0.1
    )
    result = sim.run(RunSpec(0.15, 10.0, 10.0))
    assert not result.metrics.collided and result.metrics.min_clearance > 0.0
    assert run_id(crossing, RunSpec(0.15, 10.0, 10.0), "closed-form") != run_id(
        Scenario(), RunSpec(0.15, 10.0, 10.0), "closed-form"
    )


def test_clarabel_agrees_with_the_default_path_on_real_multi_row_states(monkeypatch):
    """Every multi-row QP with a violated row of a real whole-arm run (r_o = 0.6 m), solved by
    the default path (closed form where exact, else daqp) and by Clarabel: equal to 1e-6."""
    states = []
    solve = SafetyFilter.solve_batch

    def record(self, A, b, tau=None, M_inv=None):
        for i in range(len(b)):
            if b.shape[1] > 1 and (b[i] < 0).any():
                t = tau[i] if tau is not None else np.zeros(A.shape[2])
                states.append((A[i].copy(), b[i].copy(), t.copy()))
        return solve(self, A, b, tau, M_inv)

    monkeypatch.setattr(SafetyFilter, "solve_batch", record)
    sim = Simulator(Scenario(bodies="arm"), engine="reference")
    sim.run(RunSpec(0.6, 15.0, 5.0))
    monkeypatch.setattr(SafetyFilter, "solve_batch", solve)
    assert len(states) > 1000
    default = SafetyFilter(6, sim.locked, "closed-form")
    clarabel = SafetyFilter(6, sim.locked, "clarabel")
    for A, b, tau in states:
        x, status_x = default.solve_rows(A, b, tau)
        y, status_y = clarabel.solve_rows(A, b, tau)
        assert status_x == status_y
        assert np.allclose(x, y, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(y).max()))
