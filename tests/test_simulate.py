"""Whole runs: tracking, safety, the three outcomes, and the fused loop against the modules."""

from __future__ import annotations

import numpy as np
import pytest

from cbfsweep.core.cbf import QpStatus, SafetyFilter
from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.core.metrics import TRAJECTORY_COLUMNS
from cbfsweep.core.simulate import Simulator
from cbfsweep.core.trajectory import desired_joint_motion
from cbfsweep.exceptions import ScenarioError


def joint_matrix(cols: dict[str, np.ndarray], name: str) -> np.ndarray:
    return np.column_stack([cols[f"{name}_{j}"] for j in range(6)])


def test_without_obstacle_tracking_error_stays_below_1e_3_rad():
    sim = Simulator(Scenario(obstacle_offset=(0.0, 0.0, 5.0)))
    result = sim.run(RunSpec(0.2, 10.0, 10.0))
    cols = result.trajectory_columns()
    ref = desired_joint_motion(sim.scenario, cols["t"])
    assert result.metrics.qp_active_fraction == 0.0
    assert np.abs(joint_matrix(cols, "q") - ref.q).max() < 1e-3
    assert result.metrics.end_error < 1e-6


@pytest.mark.parametrize(
    ("r_o", "k1", "k2"),
    [
        (0.05, 1, 3),
        (0.1, 3, 5),
        (0.2, 10, 10),
        (0.2, 10, 20),
        (0.4, 5, 30),
        (0.5, 20, 40),
        (0.05, 100, 100),
    ],
)
def test_real_poles_keep_h_non_negative(simulator: Simulator, r_o: float, k1: float, k2: float):
    spec = RunSpec(r_o, k1, k2)
    assert spec.real_poles
    m = simulator.run(spec).metrics
    assert m.qp_failures == 0
    assert m.min_h >= -1e-6
    assert not m.collided
    assert m.min_clearance >= simulator.scenario.r_pad - 1e-6


def test_barrier_violation_near_h_zero_is_a_first_order_discretisation_error():
    """For fast gains (κ1 = 100, κ2 = 20, r_o = 0.6) h dips to about -1.4e-3 m² at dt = 1 ms.

    The ECBF guarantee is for continuous time; with the torque held over a step the
    violation is O(dt): halving dt halves it. See docs/scenario.md.
    """
    spec = RunSpec(0.6, 100.0, 20.0)
    mins = [Simulator(Scenario(dt=dt)).run(spec).metrics.min_h for dt in (1e-3, 5e-4)]
    assert mins[0] < 0
    assert mins[1] / mins[0] == pytest.approx(0.5, abs=0.1)
    assert -mins[0] < 2e-3


def test_complex_poles_with_weak_gains_collide(simulator: Simulator):
    spec = RunSpec(0.2, 1.0, 1.0)
    assert not spec.real_poles
    m = simulator.run(spec).metrics
    assert m.collided and not m.good_run
    assert m.min_clearance < -0.1
    assert m.outcome == "collided"


def test_large_k2_over_k1_stalls_before_the_obstacle(simulator: Simulator):
    m = simulator.run(RunSpec(0.2, 10.0, 100.0)).metrics
    assert not m.collided
    assert not m.reached and m.end_error > 0.5
    assert m.outcome == "stalled"


def test_moderate_gains_avoid_and_reach(simulator: Simulator):
    m = simulator.run(RunSpec(0.2, 10.0, 10.0)).metrics
    assert m.good_run and m.outcome == "good"
    assert 0 < m.qp_active_fraction < 0.5
    assert m.max_effort_ratio < 1.0


def test_fused_loop_equals_the_readable_modules(simulator: Simulator):
    """Recompute the filter at logged states with controller/barriers/cbf and compare."""
    spec = RunSpec(0.2, 10.0, 20.0)
    cols = simulator.run(spec).trajectory_columns()
    qp = SafetyFilter(6, simulator.locked, "closed-form")
    q, v = joint_matrix(cols, "q"), joint_matrix(cols, "v")
    tau, tau_qp = joint_matrix(cols, "tau"), joint_matrix(cols, "tau_qp")
    active = 0
    for i in range(0, len(cols["t"]), 3):
        tau_nom, A, b, h = simulator.control_terms(cols["t"][i], q[i], v[i], spec)
        x, status = qp.solve(A, b, tau_nom)
        active += status == QpStatus.ACTIVE
        assert h == pytest.approx(cols["h"][i], abs=1e-12)
        assert np.allclose(x, tau_qp[i], rtol=1e-9, atol=1e-9)
        assert np.allclose(tau_nom - x, tau[i], rtol=1e-9, atol=1e-8)
    assert active > 10


def test_runs_are_deterministic(simulator: Simulator):
    a = simulator.run(RunSpec(0.3, 5.0, 10.0))
    b = simulator.run(RunSpec(0.3, 5.0, 10.0))
    assert a.run_id == b.run_id
    assert np.array_equal(a.trajectory, b.trajectory)
    assert {k: v for k, v in a.metrics.as_dict().items() if k != "wall_time_s"} == {
        k: v for k, v in b.metrics.as_dict().items() if k != "wall_time_s"
    }


def test_metrics_follow_their_definitions(simulator: Simulator):
    result = simulator.run(RunSpec(0.2, 10.0, 20.0))
    m, cols = result.metrics, result.trajectory_columns()
    assert result.trajectory.shape == (1200, len(TRAJECTORY_COLUMNS))
    p = np.column_stack([cols["p_ee_x"], cols["p_ee_y"], cols["p_ee_z"]])
    p_d = np.column_stack([cols["p_d_x"], cols["p_d_y"], cols["p_d_z"]])
    obstacle = simulator.obstacle(0.2)
    clearance = np.linalg.norm(p - obstacle.centre, axis=1) - 0.2 - simulator.scenario.r_ee
    # the logged samples are a subset of the steps the metrics use
    assert m.min_clearance <= clearance.min() + 1e-12
    assert m.min_clearance == pytest.approx(clearance.min(), abs=2e-3)
    assert m.track_sep == pytest.approx(np.linalg.norm(p - p_d, axis=1).sum() * 0.01, rel=0.02)
    tau = joint_matrix(cols, "tau")
    assert m.ctrl_effort == pytest.approx(np.abs(tau).sum() * 0.01, rel=0.02)
    assert m.ctrl_effort_dyn < m.ctrl_effort
    assert m.steps == 12000


def test_rk4_and_semi_implicit_euler_agree(simulator: Simulator):
    spec = RunSpec(0.2, 10.0, 10.0)
    euler = simulator.run(spec)
    rk4 = Simulator(Scenario(integrator="rk4"), robot=simulator.robot).run(spec)
    q_e = euler.trajectory[:, 1:7]
    q_r = rk4.trajectory[:, 1:7]
    assert np.abs(q_e - q_r).max() < 2e-2
    assert rk4.metrics.outcome == euler.metrics.outcome == "good"


@pytest.mark.slow
def test_clarabel_run_matches_the_closed_form_run(simulator: Simulator):
    spec = RunSpec(0.2, 10.0, 20.0)
    closed = simulator.run(spec)
    clarabel = Simulator(simulator.scenario, "clarabel", simulator.robot).run(spec)
    assert clarabel.solver == "clarabel" and clarabel.run_id != closed.run_id
    assert np.abs(clarabel.trajectory - closed.trajectory).max() < 1e-5
    assert clarabel.metrics.min_h == pytest.approx(closed.metrics.min_h, abs=1e-7)


def test_obstacle_containing_the_start_pose_is_refused(simulator: Simulator):
    with pytest.raises(ScenarioError, match="contains the start pose"):
        simulator.run(RunSpec(2.0, 10.0, 10.0))
