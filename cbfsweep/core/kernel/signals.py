"""What stands between the plant and the controller, for the compiled run (:mod:`.run`).

The plant's state at step k is (q_k, v_k); the controller sees a measurement of it and the
filter a perceived obstacle (``cbfsweep.core.plant``, the module docstring):

    j = max(k − d, 0),   q̂ = q_j + n_q[j],   v̂ = v_j + n_v[j]          (:func:`measure`)
    a_ref += ki z,   z ← z + (q_d,k − q̂) P dt   (∫e dt, left rectangles)   (:func:`integral_term`)
    τ_plant = τ + n_τ[k]                                                  (:func:`felt_torque`)

and the clearance metrics take the plant's own sphere centres and the true obstacles
(:func:`true_distances`). A noise array of shape (0, nv) is no noise.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from .barriers import obstacle_centres
from .jit import JIT
from .kinematics import frame_positions, joint_placements
from .model import ChainModel, FrameSet

Array = npt.NDArray[np.float64]


@njit(inline="always", **JIT)
def measure(
    k: int, delay: int, q: Array, v: Array, Q: Array, V: Array, q_noise: Array,
    v_noise: Array, q_hat: Array, v_hat: Array,
) -> None:  # fmt: skip
    """The measurement the controller uses at step k: that of step j = max(k − d, 0),
    (q_j + n_q[j], v_j + n_v[j]) into (q̂, v̂).

    Args:
        k: The step. delay: d [steps]. q, v: The plant's state at step k, (nv,).
        Q, V: The plant's states of the steps before k [rad, rad/s], (steps, nv).
        q_noise, v_noise: n_q [rad], n_v [rad/s], (steps, nv) or (0, nv): none.
        q_hat, v_hat: Out: q̂ [rad], v̂ [rad/s], (nv,).
    """
    j = max(k - delay, 0)
    for i in range(q.shape[0]):
        if j == k:
            a, b = q[i], v[i]
        else:
            a, b = Q[j, i], V[j, i]
        if q_noise.shape[0] > 0:
            a = a + q_noise[j, i]
        if v_noise.shape[0] > 0:
            b = b + v_noise[j, i]
        q_hat[i], v_hat[i] = a, b


@njit(inline="always", **JIT)
def integral_term(
    ki: float, q_d: Array, q_hat: Array, hold: float, integral: Array, a_ref: Array
) -> None:
    """a_ref ← a_ref + ki z, then z ← z + (q_d − q̂) · hold (z = ∫(q_d − q̂) dt [rad·s] by
    left rectangles over the controller's periods; no anti-windup).

    Args:
        ki: [1/s³]. q_d: Desired q at the step [rad], (nv,). q_hat: Measured q [rad], (nv,).
        hold: P dt, the time the output is held [s]. integral: z, in and out, (nv,).
        a_ref: In and out [rad/s²], (nv,).
    """
    for i in range(a_ref.shape[0]):
        a_ref[i] = a_ref[i] + ki * integral[i]
        integral[i] = integral[i] + (q_d[i] - q_hat[i]) * hold


@njit(inline="always", **JIT)
def felt_torque(k: int, tau: Array, torque_noise: Array, out: Array) -> None:
    """τ_plant = τ + n_τ[k] [N·m] into ``out``, (nv,) (τ alone when ``torque_noise`` has no
    rows)."""
    for i in range(tau.shape[0]):
        out[i] = tau[i]
    if torque_noise.shape[0] > 0:
        for i in range(tau.shape[0]):
            out[i] = out[i] + torque_noise[k, i]


@njit(**JIT)
def true_distances(
    model: ChainModel, frames: FrameSet, q: Array, centre: Array, velocity: Array, t0: Array,
    t: float, R: Array, p: Array, frame_p: Array, centres: Array, dd: Array,
) -> None:  # fmt: skip
    """|p_i(q) − c_j(t)|² of every pair k = j·bodies + i at the plant's q and the true
    obstacles (the sums of ``barriers.pair_terms``, so the same bits where the states agree).

    Args:
        model, frames: The plant's chain and the body spheres' frames. q: [rad], (nv,).
        centre, velocity, t0: The true obstacles (``Scene``). t: Time [s].
        R, p: Work (n, 3, 3), (n, 3). frame_p: Out: the spheres' centres [m], (bodies, 3).
        centres: Out: c_j(t) [m], (obstacles, 3). dd: Out: [m²], (pairs,).
    """
    joint_placements(model, q, R, p)
    frame_positions(frames, R, p, frame_p)
    obstacle_centres(centre, velocity, t0, t, centres)
    n_bodies = frame_p.shape[0]
    for j in range(centres.shape[0]):
        for i in range(n_bodies):
            d0 = frame_p[i, 0] - centres[j, 0]
            d1 = frame_p[i, 1] - centres[j, 1]
            d2 = frame_p[i, 2] - centres[j, 2]
            dd[j * n_bodies + i] = d0 * d0 + d1 * d1 + d2 * d2


__all__ = ["felt_torque", "integral_term", "measure", "true_distances"]
