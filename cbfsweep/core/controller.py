"""The nominal controller: computed torque (inverse dynamics plus PD on the tracking error)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Vector = npt.NDArray[np.float64]
Matrix = npt.NDArray[np.float64]


def reference_acceleration(
    q: Vector, v: Vector, q_d: Vector, v_d: Vector, a_d: Vector, kp: float, kd: float
) -> Vector:
    """a_ref = q̈_d − K_d(q̇ − q̇_d) − K_p(q − q_d) [rad/s²], shape (nv,).

    Args:
        q, v: Measured position [rad] and velocity [rad/s], shape (nv,).
        q_d, v_d, a_d: Desired position, velocity, acceleration, shape (nv,).
        kp: Proportional gain [1/s²].
        kd: Derivative gain [1/s].
    """
    return a_d - kd * (v - v_d) - kp * (q - q_d)


def computed_torque(M: Matrix, nle: Vector, a_ref: Vector) -> Vector:
    """τ_nom = M(q)·a_ref + C(q, q̇)q̇ + G(q) [N·m], shape (nv,).

    Args:
        M: Joint-space inertia [kg·m²], shape (nv, nv).
        nle: Non-linear effects C(q, q̇)q̇ + G(q) [N·m], shape (nv,).
        a_ref: Reference acceleration from :func:`reference_acceleration`, shape (nv,).
    """
    return M @ a_ref + nle
