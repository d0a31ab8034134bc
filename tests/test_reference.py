"""The reference loop (core/reference.py), one run at a time: its physics and its invariants.

Computed torque cancels the dynamics, so the loop's q̈ = a_ref − M⁻¹ τ_qp is the plant's
M⁻¹(τ − C q̇ − G) = ABA(q, q̇, τ) with the applied τ = τ_nom − τ_qp; the filter is off exactly
when τ_qp = 0; a run that is not finite at a logged step stops there.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cbfsweep.core.cbf import QpStatus
from cbfsweep.core.config import ObstacleSpec, RunSpec, Scenario
from cbfsweep.core.reference import Plant, Trace, obstacle_centres, reference_run, rk4_step
from cbfsweep.core.simulate import Simulator

SHORT = Scenario(t_end=6.0, t_move=5.0)
GOOD = RunSpec(0.2, 10.0, 10.0)
WILD = RunSpec(0.5, 1e8, 1e-6)  # κ1 ≫ κ2²/4 at dt = 1 ms: the filter's poles are unstable


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator(SHORT)


@pytest.fixture(scope="module")
def plant(sim: Simulator) -> Plant:
    return sim.plant


@pytest.fixture(scope="module")
def good(plant: Plant, sim: Simulator) -> Trace:
    return reference_run(plant, sim.obstacles(GOOD.r_o), GOOD.k1, GOOD.k2)


def test_with_the_filter_off_no_torque_is_filtered_and_it_tracks(plant: Plant, sim: Simulator):
    """filter_on=False: τ_qp = 0 and no status at every step, and the PD loop tracks q_d."""
    off = reference_run(plant, sim.obstacles(GOOD.r_o), GOOD.k1, GOOD.k2, filter_on=False)
    assert off.done == plant.steps and off.finite
    assert not off.tau_qp.any() and not off.status.any()
    q_d = Simulator(SHORT).reference[1]
    assert np.abs(off.q - q_d).max() < 1e-3
    assert off.h_min.min() < 0.0  # without the filter this run enters the barrier sphere


def test_the_applied_torque_is_computed_torque_minus_the_filter(plant: Plant, good: Trace):
    """τ + τ_qp = M a_ref + C q̇ + G (CRBA and the nonlinear effects, not the loop's RNEA),
    G = G(q), and the filter acted on a real share of the steps."""
    model, data = plant.model, plant.model.createData()
    active = np.flatnonzero(good.status == QpStatus.ACTIVE)
    assert len(active) > 0.1 * good.done
    assert np.abs(good.tau_qp[active]).max() > 1.0
    for k in [*range(0, good.done, 401), *active[::97]]:
        q, v, a = good.q[k], good.v[k], good.a_ref[k]
        tau_nom = pin.crba(model, data, q) @ a + pin.nonLinearEffects(model, data, q, v)
        scale = 1.0 + np.abs(tau_nom).max()
        assert np.abs(good.tau[k] + good.tau_qp[k] - tau_nom).max() < 1e-12 * scale
        gravity = pin.computeGeneralizedGravity(model, data, q)
        assert np.abs(good.gravity[k] - gravity).max() < 1e-12 * scale


def test_a_step_moves_by_the_plant_dynamics_of_the_applied_torque(plant: Plant, good: Trace):
    """(v_{k+1} − v_k)/dt = ABA(q_k, v_k, τ_k) to 1e-10 (the dynamics the loop cancels), and
    q_{k+1} = q_k + v_{k+1} dt (semi-implicit Euler), on steps with and without the filter."""
    model, data = plant.model, plant.model.createData()
    active = np.flatnonzero(good.status[:-1] == QpStatus.ACTIVE)
    worst = 0.0
    for k in [*range(0, good.done - 1, 503), *active[::61]]:
        qdd = pin.aba(model, data, good.q[k], good.v[k], good.tau[k])
        fd = (good.v[k + 1] - good.v[k]) / plant.dt
        worst = max(worst, float(np.abs(qdd - fd).max() / (1.0 + np.abs(qdd).max())))
        assert np.array_equal(good.q[k + 1], good.q[k] + good.v[k + 1] * plant.dt)
    assert worst < 1e-10
    k = int(active[len(active) // 2])  # the filter changed the acceleration there
    assert np.abs((good.v[k + 1] - good.v[k]) / plant.dt - good.a_ref[k]).max() > 1e-3


def test_the_filter_holds_the_barrier_row_where_it_acts(plant: Plant, good: Trace):
    """At an active step of the one-row closed form, A τ_qp = b: ḧ + κ2 ḣ + κ1 h = 0 with the
    applied torque τ = τ_nom − τ_qp, from the textbook formulas (Simulator.control_terms)."""
    sim = Simulator(SHORT)
    active = np.flatnonzero(good.status == QpStatus.ACTIVE)
    for k in active[:: max(1, len(active) // 25)]:
        tau_nom, A, b, h = sim.control_terms(k * plant.dt, good.q[k], good.v[k], GOOD)
        assert b < 0.0 and h == pytest.approx(good.h_min[k], rel=1e-12, abs=1e-12)
        assert float(A @ good.tau_qp[k]) == pytest.approx(b, rel=1e-9, abs=1e-9)
        assert np.allclose(good.tau[k] + good.tau_qp[k], tau_nom, rtol=1e-12, atol=1e-10)
        assert not good.tau_qp[k, 3:].any()  # the locked wrists


def test_a_run_not_finite_at_a_logged_step_stops_there(plant: Plant, sim: Simulator):
    """The state is checked at every logged step: the first one that is not finite is the
    run's last step (done = k + 1), the logged position after it is NaN, finite is False."""
    with np.errstate(over="ignore", invalid="ignore"):
        wild = reference_run(plant, sim.obstacles(WILD.r_o), WILD.k1, WILD.k2)
    k = wild.done - 1
    assert not wild.finite and 0 < k < plant.steps - 1 and k % plant.log_every == 0
    assert not (np.isfinite(wild.q[k]).all() and np.isfinite(wild.v[k]).all())
    before = k - plant.log_every
    assert np.isfinite(wild.q[before]).all() and np.isfinite(wild.v[before]).all()
    assert len(wild.q) == len(wild.tau) == len(wild.status) == wild.done
    assert len(wild.p) == wild.done + 1 and np.isnan(wild.p[-1]).all()
    assert np.isfinite(wild.p[: k - plant.log_every]).all()


def test_rk4_and_euler_runs_are_close(good: Trace):
    """RK4 of the plant (ABA at each stage) against semi-implicit Euler, same run: O(dt) apart."""
    rk4_sim = Simulator(Scenario(t_end=6.0, t_move=5.0, integrator="rk4"))
    rk4 = reference_run(rk4_sim.plant, rk4_sim.obstacles(GOOD.r_o), GOOD.k1, GOOD.k2)
    assert rk4.done == good.done and rk4.finite
    assert 0.0 < np.abs(rk4.q - good.q).max() < 2e-2


def test_an_rk4_step_is_fourth_order(plant: Plant, good: Trace):
    """rk4_step of H against two of H/2, both against 512 steps of H/512, from a filtered state
    with its τ held: one step's error is 2⁴ = 16 times two half steps' (fourth order)."""
    model, data = plant.model, plant.model.createData()
    k = 2500
    q, v, tau = good.q[k], good.v[k], good.tau[k]

    def steps(h: float, n: int) -> np.ndarray:
        q_n, v_n = q, v
        for _ in range(n):
            q_n, v_n = rk4_step(model, data, q_n, v_n, tau, h / n)
        return np.concatenate([q_n, v_n])

    exact = steps(0.04, 512)
    ratio = np.abs(steps(0.04, 1) - exact).max() / np.abs(steps(0.04, 2) - exact).max()
    assert 13.0 < ratio < 19.0


def test_each_pair_clearance_is_its_minimum_over_the_run():
    """One body, two obstacles (one moving): each pair's clearance is the minimum over every
    step and the state after the last of |p − c_j(t)| − r_ee − r_j, from the logged p."""
    scenario = Scenario(
        t_end=4.0,
        t_move=3.0,
        obstacles=(
            ObstacleSpec(phase=0.5, offset=(0.0, 0.4, 0.0), velocity=(0.0, -0.1, 0.0)),
            ObstacleSpec(radius=0.1, phase=0.8, offset=(0.0, 0.0, 0.25)),
        ),
    )
    moving = Simulator(scenario)
    plant, obstacles = moving.plant, moving.obstacles(0.15)
    run = reference_run(plant, obstacles, 10.0, 10.0)
    assert run.finite and (run.status == QpStatus.ACTIVE).any()
    t = np.arange(plant.steps + 1) * plant.dt
    centres = obstacle_centres(obstacles, t)  # (steps + 1, obstacles, 3)
    gap = np.linalg.norm(run.p[:, None, :] - centres, axis=2) - plant.pair_radii(obstacles)[1]
    assert np.allclose(run.clearance, gap.min(axis=0), rtol=0.0, atol=1e-15)
    r_m2 = plant.pair_radii(obstacles)[0]
    h = (np.linalg.norm(run.p[:-1, None, :] - centres[:-1], axis=2) ** 2 - r_m2).min(axis=1)
    assert np.allclose(run.h_min, h, rtol=0.0, atol=1e-12)
