"""Computed-torque tracking of one whole run in one compiled call (no safety filter).

The controller computes τ from its model, the plant moves by its own model:

    a_ref = f_k − (K_d v + K_p q),      f_k = q̈_d + K_d q̇_d + K_p q_d (the feedforward),
    τ     = M_c(q) a_ref + C_c(q, v) v + G_c(q)          (RNEA of the controller's model),
    q̈     = M_p(q)⁻¹ (τ − C_p(q, v) v − G_p(q))         (CRBA, RNEA and Cholesky of the plant's),
    v ← v + q̈ dt,   q ← q + v dt                         (semi-implicit Euler).

With the same model on both sides q̈ = a_ref up to rounding, which is what the simulator's
loop (:mod:`cbfsweep.core.reference`) integrates when the filter is off.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from .dynamics import cholesky, cholesky_solve, crba, inverse_dynamics, pose_terms, rnea_forces
from .jit import JIT
from .kinematics import frame_positions, joint_motions, joint_placements
from .model import ChainModel, FrameSet
from .workspace import Workspace

Array = npt.NDArray[np.float64]


@njit(**JIT)
def forward_dynamics(model: ChainModel, q: Array, v: Array, tau: Array, ws: Workspace) -> bool:
    """ws.qdd = M(q)⁻¹ (τ − C(q, v) v − G(q)), M by CRBA and its Cholesky factor.

    Args:
        model: The plant.
        q, v: Joint positions and velocities, shape (n,) [rad, rad/s].
        tau: Applied torques, shape (n,) [N·m].
        ws: Work arrays; out: ``qdd`` [rad/s²], and the poses, ``M``, ``L``, ``nle`` at q.

    Returns:
        False if M is not positive definite (``qdd`` is then not set).
    """
    pose_terms(model, q, ws)
    crba(model, ws, ws.M)
    joint_motions(model, ws.S, v, ws.zeros, True, ws.vel, ws.acc)
    rnea_forces(model, ws, ws.zeros, ws.nle)
    if not cholesky(ws.M, ws.L):
        return False
    for i in range(q.shape[0]):
        ws.tau[i] = tau[i] - ws.nle[i]
    cholesky_solve(ws.L, ws.tau, ws.qdd)
    return True


@njit(**JIT)
def tracking_run(
    controller: ChainModel,
    plant: ChainModel,
    frames: FrameSet,
    q0: Array,
    feedforward: Array,
    kp: float,
    kd: float,
    dt: float,
    ws_controller: Workspace,
    ws_plant: Workspace,
    Q: Array,
    V: Array,
    A_REF: Array,
    TAU: Array,
    P: Array,
    q: Array,
    v: Array,
) -> int:
    """Simulate one run of computed-torque tracking from (q0, v = 0).

    Args:
        controller, plant: The controller's and the plant's models (may be the same).
        frames: The plant's frames; frame 0's position is logged.
        q0: Start configuration, shape (n,) [rad].
        feedforward: f_k at each step, shape (steps, n) [rad/s²].
        kp, kd: PD gains [1/s², 1/s].
        dt: Step [s].
        ws_controller, ws_plant: Work arrays of each model.
        Q, V, A_REF, TAU: Out: q, v, a_ref, τ at each step, shape (steps, n).
        P: Out: frame 0's position at each step and after the last, shape (steps + 1, 3) [m].
        q, v: Out: the state after the last step simulated, shape (n,).

    Returns:
        The steps simulated: ``steps``, or fewer if the state stopped being finite or the
        plant's M stopped being positive definite (the rows after it are not written).
    """
    n, steps = q0.shape[0], feedforward.shape[0]
    for i in range(n):
        q[i], v[i] = q0[i], 0.0
    for k in range(steps):
        finite = True
        for i in range(n):
            Q[k, i], V[k, i] = q[i], v[i]
            A_REF[k, i] = feedforward[k, i] - (kd * v[i] + kp * q[i])
            finite = finite and np.isfinite(q[i]) and np.isfinite(v[i])
        if not finite:
            return k
        inverse_dynamics(controller, q, v, A_REF[k], ws_controller, TAU[k])
        if not forward_dynamics(plant, q, v, TAU[k], ws_plant):
            return k
        frame_positions(frames, ws_plant.R, ws_plant.p, ws_plant.frame_p)
        for r in range(3):
            P[k, r] = ws_plant.frame_p[0, r]
        for i in range(n):
            v[i] = v[i] + ws_plant.qdd[i] * dt
            q[i] = q[i] + v[i] * dt
    joint_placements(plant, q, ws_plant.R, ws_plant.p)
    frame_positions(frames, ws_plant.R, ws_plant.p, ws_plant.frame_p)
    for r in range(3):
        P[steps, r] = ws_plant.frame_p[0, r]
    return steps


__all__ = ["forward_dynamics", "tracking_run"]
