"""The desired motion: quintic boundary conditions, derivatives, and the semicircle."""

from __future__ import annotations

import numpy as np

from cbfsweep.core.config import Scenario
from cbfsweep.core.robot import Robot
from cbfsweep.core.trajectory import desired_joint_motion, quintic


def test_quintic_boundary_conditions():
    s, ds, dds = quintic(np.array([0.0, 1.0]))
    assert np.allclose(s, [0, 1])
    assert np.allclose(ds, 0)
    assert np.allclose(dds, 0)
    assert quintic(0.5)[0] == 0.5


def test_reference_derivatives_match_finite_differences(scenario: Scenario):
    t = np.linspace(0.01, scenario.t_move - 0.01, 200)
    eps = 1e-6
    ref = desired_joint_motion(scenario, t)
    plus = desired_joint_motion(scenario, t + eps)
    minus = desired_joint_motion(scenario, t - eps)
    assert np.allclose(ref.v, (plus.q - minus.q) / (2 * eps), atol=1e-7)
    assert np.allclose(ref.a, (plus.v - minus.v) / (2 * eps), atol=1e-7)


def test_reference_holds_after_the_move(scenario: Scenario):
    ref = desired_joint_motion(scenario, np.array([scenario.t_move, 11.0, scenario.t_end]))
    assert np.allclose(ref.q[:, 0], np.pi)
    assert np.allclose(ref.v, 0)
    assert np.allclose(ref.a, 0)


def test_end_effector_path_is_a_horizontal_semicircle(scenario: Scenario, robot: Robot):
    t = np.linspace(0, scenario.t_end, 121)
    p = robot.positions(desired_joint_motion(scenario, t).q)
    radius = np.hypot(p[:, 0], p[:, 1])
    assert np.ptp(radius) < 1e-9
    assert np.ptp(p[:, 2]) < 1e-9
    assert np.allclose(p[-1, :2], -p[0, :2], atol=1e-9)
