"""The plant's dynamics with its friction, for the compiled run (:mod:`.run`).

The plant is the simulated robot: its own model (a payload, scaled link masses:
``Robot.plant_model``) and joint friction f_i(w) = b_i w + c_i tanh(w / ε), viscous (b) and
Coulomb (c, smoothed over ε = :data:`COULOMB_EPSILON`). :func:`plant_dynamics` gives its q̈
with the friction taken at the step's end velocity (semi-implicit Euler) or at the start
(RK4's stages); Coulomb friction makes that an equation in q̈ that :func:`implicit_friction`
solves by Newton's method. ``tests/test_plant.py`` holds them to Pinocchio.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from .dynamics import cholesky, cholesky_solve, crba, pose_terms, rnea_forces
from .jit import JIT
from .kinematics import joint_motions
from .model import ChainModel
from .workspace import Workspace

Array = npt.NDArray[np.float64]

#: The velocity scale of the plant's Coulomb friction, c tanh(v / ε) [rad/s].
COULOMB_EPSILON = 1e-3
#: Newton's iterations on the plant's implicit friction at most, and its tolerance: the
#: residual's largest entry against 1 + that of τ − C_p v − G_p [N·m].
NEWTON_ITERATIONS, NEWTON_TOLERANCE = 50, 1e-12


@njit(inline="always", **JIT)
def friction(b: float, c: float, w: float) -> tuple[float, float]:
    """A joint's friction torque f(w) = b w + c tanh(w / ε) [N·m] and its slope f′(w)
    [N·m·s/rad] at velocity w [rad/s] (ε = :data:`COULOMB_EPSILON`)."""
    smooth = np.tanh(w / COULOMB_EPSILON)
    return b * w + c * smooth, b + c / COULOMB_EPSILON * (1.0 - smooth * smooth)


@njit(**JIT)
def friction_residual(
    M: Array, rhs: Array, v: Array, a: Array, h: float, b: Array, c: Array, r: Array
) -> float:
    """r = M a + f(v + h a) − rhs into ``r``; returns its largest |r_i| [N·m].

    Args:
        M: The plant's M_p, (nv, nv). rhs: τ − C_p v − G_p [N·m], (nv,). v: [rad/s], (nv,).
        a: The acceleration tried [rad/s²], (nv,). h: [s]. b, c: Friction, (nv,).
    """
    n, largest = a.shape[0], 0.0
    for i in range(n):
        s = -rhs[i] + friction(b[i], c[i], v[i] + h * a[i])[0]
        for j in range(n):
            s += M[i, j] * a[j]
        r[i] = s
        largest = max(largest, abs(s))
    return largest


@njit(**JIT)
def implicit_friction(
    M: Array, rhs: Array, v: Array, h: float, b: Array, c: Array, a: Array, J: Array,
    L: Array, r: Array, step: Array,
) -> None:  # fmt: skip
    """Solve M a + f(v + h a) = rhs for a (the plant's q̈ with its friction at the step's end
    velocity, f of :func:`friction`) by Newton's method with a halving line search, from the
    ``a`` given (the solution of the system linearised at v). f is increasing, so the system
    is M plus a monotone map: each Newton step's matrix M + h diag(f′) is positive definite.

    Args:
        M: M_p, (nv, nv). rhs: τ − C_p v − G_p [N·m], (nv,). v: [rad/s], (nv,). h: dt [s].
        b, c: Viscous and Coulomb friction, (nv,). a: In and out [rad/s²], (nv,).
        J, L: Work (nv, nv). r, step: Work (nv,).
    """
    n = a.shape[0]
    scale = 1.0
    for i in range(n):
        scale = max(scale, 1.0 + abs(rhs[i]))
    norm = friction_residual(M, rhs, v, a, h, b, c, r)
    for _ in range(NEWTON_ITERATIONS):
        if not norm > NEWTON_TOLERANCE * scale:  # converged (or NaN: left to the check)
            return
        for i in range(n):
            for j in range(n):
                J[i, j] = M[i, j]
            J[i, i] += h * friction(b[i], c[i], v[i] + h * a[i])[1]
        if not cholesky(J, L):
            return
        cholesky_solve(L, r, step)
        t = 1.0
        for _ in range(30):  # halve the step until the residual shrinks
            for i in range(n):
                a[i] -= t * step[i]
            trial = friction_residual(M, rhs, v, a, h, b, c, r)
            if trial < norm:
                norm = trial
                break
            for i in range(n):
                a[i] += t * step[i]
            t *= 0.5
        else:
            friction_residual(M, rhs, v, a, h, b, c, r)
            return


@njit(**JIT)
def plant_dynamics(
    plant: ChainModel, q: Array, v: Array, tau: Array, b: Array, c: Array, h: float,
    ws: Workspace, J: Array, r: Array, step: Array,
) -> None:  # fmt: skip
    """The plant's q̈ at (q, v) into ``ws.qdd``: the solution a of

        M_p a + f(v + h a) = τ − C_p v − G_p,   f_i(w) = b_i w + c_i tanh(w / ε),

    its friction, viscous (b) and Coulomb (c, smoothed over ε = :data:`COULOMB_EPSILON`),
    taken at the step's end velocity v + h a. With h = dt (semi-implicit Euler) friction much
    stiffer than a light joint's M_ii / dt stays stable, and a joint that friction stops stays
    stopped instead of flipping its sign at every step; h = 0 (RK4's stages) is the plain
    M_p a = τ − f(v) − C_p v − G_p. Viscous friction alone is linear: one solve of
    (M_p + h B) a = τ − C_p v − G_p − B v; Coulomb friction adds :func:`implicit_friction`.
    A plant whose M_p is not positive definite gets a NaN q̈ (the run stops at its next
    finiteness check). Not inlined: Euler and RK4's four stages call it, and five inlined
    copies of CRBA and RNEA made the run's compilation several times longer.

    Args:
        plant: The plant's model. q, v: State, (nv,). tau: The applied torque [N·m], (nv,).
        b, c: Viscous [N·m·s/rad] and Coulomb [N·m] friction, (nv,). h: [s], ≥ 0.
        ws: The plant's work arrays; out: ``qdd`` [rad/s²]. J: Work (nv, nv). r, step: (nv,).
    """
    pose_terms(plant, q, ws)
    crba(plant, ws, ws.M)
    joint_motions(plant, ws.S, v, ws.zeros, True, ws.vel, ws.acc)
    rnea_forces(plant, ws, ws.zeros, ws.nle)
    n, coulomb = q.shape[0], False
    for i in range(n):
        f, slope = friction(b[i], c[i], v[i])
        for j in range(n):
            J[i, j] = ws.M[i, j]
        J[i, i] += h * slope
        ws.tau[i] = tau[i] - ws.nle[i]  # the right-hand side, τ − C_p v − G_p
        r[i] = ws.tau[i] - f
        coulomb = coulomb or c[i] > 0.0
    if not cholesky(J, ws.L):
        for i in range(n):
            ws.qdd[i] = np.nan
        return
    cholesky_solve(ws.L, r, ws.qdd)
    if coulomb and h > 0.0:
        implicit_friction(ws.M, ws.tau, v, h, b, c, ws.qdd, J, ws.L, r, step)


__all__ = [
    "COULOMB_EPSILON",
    "NEWTON_ITERATIONS",
    "NEWTON_TOLERANCE",
    "friction",
    "friction_residual",
    "implicit_friction",
    "plant_dynamics",
]
