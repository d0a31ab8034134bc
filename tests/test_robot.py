"""Dynamics identities of the UR10 model: symmetry, finite differences, consistency."""

from __future__ import annotations

import numpy as np
import pytest

from cbfsweep.core.config import Scenario
from cbfsweep.core.robot import Robot
from cbfsweep.exceptions import ConfigError


def random_states(rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(rng.uniform(-np.pi, np.pi, 6), rng.uniform(-2.0, 2.0, 6)) for _ in range(n)]


def test_mass_matrix_is_symmetric_positive_definite(robot: Robot, rng: np.random.Generator):
    for q, _ in random_states(rng, 50):
        M = robot.mass_matrix(q)
        assert np.allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 1e-4


def test_jacobian_matches_finite_differences_of_forward_kinematics(
    robot: Robot, rng: np.random.Generator
):
    eps = 1e-6
    for q, _ in random_states(rng, 20):
        J = robot.jacobian(q)
        J_fd = np.column_stack(
            [
                (robot.position(q + eps * e) - robot.position(q - eps * e)) / (2 * eps)
                for e in np.eye(6)
            ]
        )
        assert np.allclose(J, J_fd, atol=1e-8)


def test_jdot_v_matches_finite_differences(robot: Robot, rng: np.random.Generator):
    """J̇q̇ = d/dt [J(q + t q̇) q̇] at t = 0 (the classical acceleration, not the spatial one)."""
    eps = 1e-6
    for q, v in random_states(rng, 20):
        fd = (robot.jacobian(q + eps * v) @ v - robot.jacobian(q - eps * v) @ v) / (2 * eps)
        assert np.allclose(robot.jdot_v(q, v), fd, atol=1e-6)


def test_point_acceleration_is_second_derivative_of_position(
    robot: Robot, rng: np.random.Generator
):
    """p̈ = J a + J̇ v along q(t) = q + v t + a t²/2."""
    dt = 1e-4
    for q, v in random_states(rng, 10):
        a = rng.uniform(-3, 3, 6)
        p = [robot.position(q + v * t + 0.5 * a * t * t) for t in (-dt, 0.0, dt)]
        fd = (p[0] - 2 * p[1] + p[2]) / dt**2
        assert np.allclose(robot.jacobian(q) @ a + robot.jdot_v(q, v), fd, atol=1e-5)


def test_forward_dynamics_inverts_inverse_dynamics(robot: Robot, rng: np.random.Generator):
    for q, v in random_states(rng, 20):
        tau = rng.uniform(-50, 50, 6)
        a = robot.forward_dynamics(q, v, tau)
        M = robot.mass_matrix(q)
        assert np.allclose(M @ a + robot.nonlinear_effects(q, v), tau, atol=1e-8)


def test_gravity_torque_is_the_gradient_of_potential_energy(robot: Robot, rng: np.random.Generator):
    """G(q) = ∂V/∂q with V = -Σ m_i gᵀ c_i; checked by finite differences of V."""
    import pinocchio as pin

    model, data = robot.model, robot.data
    eps = 1e-6
    for q, _ in random_states(rng, 5):
        G = robot.gravity_torque(q)
        dV = [
            (
                pin.computePotentialEnergy(model, data, q + eps * e)
                - pin.computePotentialEnergy(model, data, q - eps * e)
            )
            / (2 * eps)
            for e in np.eye(6)
        ]
        assert np.allclose(G, dV, atol=1e-6)


def test_start_pose_matches_the_documented_geometry(robot: Robot, scenario: Scenario):
    p = robot.position(np.array(scenario.q0))
    assert np.hypot(p[0], p[1]) == pytest.approx(1.26, abs=0.01)
    assert p[2] == pytest.approx(0.19, abs=0.01)


def test_unknown_frame_is_refused_with_the_available_names():
    with pytest.raises(ConfigError, match="tool0"):
        Robot(Scenario(frame="tool_typo"))


def test_q0_of_wrong_length_is_refused():
    with pytest.raises(ConfigError, match="q0 has 3 entries"):
        Robot(Scenario(q0=(0.0, 0.0, 0.0), sweep_joint=0))
