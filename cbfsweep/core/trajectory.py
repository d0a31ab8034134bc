"""The desired motion: one joint follows a quintic from q0 to q0 + sweep_angle, then holds.

q_d(t) = q0 + e_j · Δ · s(t / T_move), s(x) = 10x³ − 15x⁴ + 6x⁵ on [0, 1], held at 1 after.
With the default scenario the base joint turns by π, so the end effector sweeps a
semicircle about the base axis in a plane parallel to x-y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .config import Scenario

Array = npt.NDArray[np.float64]


def quintic(x_in: Array | float) -> tuple[Array, Array, Array]:
    """s(x), s'(x), s''(x) of the minimum-jerk quintic, clamped to x ∈ [0, 1]."""
    x: Array = np.clip(np.asarray(x_in, dtype=float), 0.0, 1.0)
    s = x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
    ds = 30.0 * x**2 * (1.0 - x) ** 2
    dds = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)
    return s, ds, dds


@dataclass(frozen=True)
class Reference:
    """Desired joint motion sampled at every control step.

    Attributes:
        t: Times [s], shape (N,).
        q: Desired positions [rad], shape (N, nq).
        v: Desired velocities [rad/s], shape (N, nv).
        a: Desired accelerations [rad/s²], shape (N, nv).
    """

    t: Array
    q: Array
    v: Array
    a: Array


def desired_joint_motion(scenario: Scenario, t: Array) -> Reference:
    """q_d, q̇_d, q̈_d at times ``t`` [s], shape (N,) -> each (N, nq)."""
    t = np.asarray(t, dtype=float)
    T = scenario.t_move
    s, ds, dds = quintic(t / T)
    inside = (t >= 0.0) & (t <= T)
    ds = np.where(inside, ds, 0.0)
    dds = np.where(inside, dds, 0.0)
    n = len(scenario.q0)
    q = np.tile(np.asarray(scenario.q0, dtype=float), (len(t), 1))
    v = np.zeros((len(t), n))
    a = np.zeros((len(t), n))
    j, delta = scenario.sweep_joint, scenario.sweep_angle
    q[:, j] += delta * s
    v[:, j] = delta * ds / T
    a[:, j] = delta * dds / (T * T)
    return Reference(t=t, q=q, v=v, a=a)


def control_times(scenario: Scenario) -> Array:
    """Times of the control steps k·dt, k = 0..steps-1 [s]."""
    return np.arange(scenario.steps, dtype=float) * scenario.dt
