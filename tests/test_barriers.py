"""The ECBF terms against finite differences along real motions."""

from __future__ import annotations

import numpy as np

from cbfsweep.core.barriers import SphereObstacle, ecbf_constraint
from cbfsweep.core.robot import Robot


def test_h_derivatives_match_finite_differences(robot: Robot, rng: np.random.Generator):
    """ḣ and ḧ_nom from ecbf_constraint equal the derivatives of h(p(q(t)))."""
    obstacle = SphereObstacle(centre=np.array([0.3, 1.0, 0.4]), r_o=0.2, r_ee=0.1, r_pad=0.05)
    dt = 1e-4
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        v = rng.uniform(-1.5, 1.5, 6)
        a = rng.uniform(-3, 3, 6)
        p = robot.position(q)
        J = robot.jacobian(q)
        M_inv = np.linalg.inv(robot.mass_matrix(q))
        k1, k2 = 0.0, 1.0  # b = ḧ + ḣ; then k2 = 0 isolates ḧ
        _, b_dot, h0 = ecbf_constraint(
            p, J @ v, J @ a + robot.jdot_v(q, v), J, M_inv, obstacle.centre, obstacle.r_m, k1, k2
        )
        _, h_ddot, _ = ecbf_constraint(
            p, J @ v, J @ a + robot.jdot_v(q, v), J, M_inv, obstacle.centre, obstacle.r_m, 0.0, 0.0
        )
        hs = [obstacle.barrier(robot.position(q + v * t + 0.5 * a * t * t)) for t in (-dt, 0, dt)]
        assert h0 == hs[1]
        h_dot_fd = (hs[2] - hs[0]) / (2 * dt)
        h_ddot_fd = (hs[0] - 2 * hs[1] + hs[2]) / dt**2
        assert np.isclose(b_dot - h_ddot, h_dot_fd, atol=1e-6)
        assert np.isclose(h_ddot, h_ddot_fd, atol=1e-4)


def test_constraint_row_is_the_torque_sensitivity_of_h_ddot(robot: Robot, rng: np.random.Generator):
    """ḧ(τ_nom − δ) = ḧ_nom − A δ: A is exactly how a filter torque changes ḧ."""
    obstacle = SphereObstacle(centre=np.array([-0.2, 1.2, 0.2]), r_o=0.2, r_ee=0.1, r_pad=0.05)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 6)
        v = rng.uniform(-1, 1, 6)
        tau_nom = rng.uniform(-40, 40, 6)
        delta = rng.uniform(-5, 5, 6)
        p, J = robot.position(q), robot.jacobian(q)
        M_inv = np.linalg.inv(robot.mass_matrix(q))

        def h_ddot(tau: np.ndarray, q=q, v=v, p=p, J=J, M_inv=M_inv) -> float:
            a = robot.forward_dynamics(q, v, tau)
            _, value, _ = ecbf_constraint(
                p,
                J @ v,
                J @ a + robot.jdot_v(q, v),
                J,
                M_inv,
                obstacle.centre,
                obstacle.r_m,
                0.0,
                0.0,
            )
            return value

        A, _, _ = ecbf_constraint(
            p, J @ v, np.zeros(3), J, M_inv, obstacle.centre, obstacle.r_m, 0.0, 0.0
        )
        assert np.isclose(h_ddot(tau_nom - delta), h_ddot(tau_nom) - A @ delta, atol=1e-8)


def test_clearance_and_barrier_agree_on_the_sign():
    obstacle = SphereObstacle(centre=np.zeros(3), r_o=0.2, r_ee=0.1, r_pad=0.05)
    on_barrier = np.array([0.35, 0, 0])
    touching = np.array([0.30, 0, 0])
    assert abs(obstacle.barrier(on_barrier)) < 1e-12
    assert np.isclose(obstacle.clearance(on_barrier), obstacle.r_pad)
    assert abs(obstacle.clearance(touching)) < 1e-12
    assert obstacle.barrier(touching) < 0
