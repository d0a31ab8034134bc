"""Compiled dynamics: body inertias, CRBA M(q), RNEA τ = M a + C v + G, and Cholesky.

Like :mod:`.kinematics`: ``@njit(inline="always", **JIT)`` (:mod:`.jit`), explicit loops, no
BLAS, no temporary arrays.
A body's spatial inertia about the world origin O, in world axes, is given by its mass m,
first moment h = m c (c its centre of mass) and rotational inertia I_O about O; it maps a
motion (v_O, ω) to the momentum

    (m v_O + ω × h,  h × v_O + I_O ω)        [N·s, N·m·s].

Joint torques are N·m for revolute and N for prismatic joints; "N·m" below means either.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from .jit import JIT
from .kinematics import cross, joint_motions, joint_placements, mat3_vec, motion_subspaces
from .model import ChainModel
from .workspace import Workspace

Array = npt.NDArray[np.float64]


@njit(inline="always", **JIT)
def body_inertias(model: ChainModel, R: Array, p: Array, h: Array, I_O: Array) -> None:
    """Each body's inertia about O in world axes: c = pₖ + ⁰Rₖ cₖ, h = m c,
    I_O = ⁰Rₖ I_c ⁰Rₖᵀ + m (|c|² 1 − c cᵀ) (the parallel-axis theorem).

    Args:
        model: The chain (mass [kg], com [m] and inertia [kg·m²] in joint frames).
        R, p: Joint poses, shapes (n, 3, 3), (n, 3) [m].
        h: Out: first moments, shape (n, 3) [kg·m].
        I_O: Out: rotational inertias about O, shape (n, 3, 3) [kg·m²].
    """
    for k in range(model.parent.shape[0]):
        m = model.mass[k]
        com = model.com[k]
        Ic = model.inertia[k]
        x0, x1, x2 = mat3_vec(R[k], com[0], com[1], com[2])
        c0, c1, c2 = p[k, 0] + x0, p[k, 1] + x1, p[k, 2] + x2
        h[k, 0], h[k, 1], h[k, 2] = m * c0, m * c1, m * c2
        cc = c0 * c0 + c1 * c1 + c2 * c2
        for i in range(3):
            ci = c0 if i == 0 else (c1 if i == 1 else c2)
            # row i of R I_c, then its products with the rows of R: (R I_c Rᵀ)_ij
            r0, r1, r2 = mat3_vec(Ic.T, R[k, i, 0], R[k, i, 1], R[k, i, 2])
            for j in range(3):
                cj = c0 if j == 0 else (c1 if j == 1 else c2)
                rot = r0 * R[k, j, 0] + r1 * R[k, j, 1] + r2 * R[k, j, 2]
                I_O[k, i, j] = rot + m * ((cc if i == j else 0.0) - ci * cj)


@njit(inline="always", **JIT)
def crba(model: ChainModel, ws: Workspace, M: Array) -> None:
    """Joint-space inertia by the composite-rigid-body algorithm.

    Composite inertias I^c_k = I_k + Σ_{children} I^c (sums: all are about O, in world axes),
    built from the tip down; then Fₖ = I^c_k Sₖ and M_jk = M_kj = Sⱼ · Fₖ for k and each
    ancestor j of k; M_kk gets the armature. Pairs on different branches stay 0.

    Args:
        model: The chain.
        ws: Workspace with ``S``, ``h`` and ``I_O`` filled (:func:`body_inertias`); its
            ``composite_*`` arrays are overwritten.
        M: Out: shape (n, n) [kg·m²], symmetric.
    """
    n = model.parent.shape[0]
    S, cm, ch, cI = ws.S, ws.composite_mass, ws.composite_h, ws.composite_inertia
    for k in range(n):
        cm[k] = model.mass[k]
        for i in range(3):
            ch[k, i] = ws.h[k, i]
            for j in range(3):
                cI[k, i, j] = ws.I_O[k, i, j]
        for j in range(n):
            M[k, j] = 0.0
    for k in range(n - 1, -1, -1):
        s0, s1, s2, s3, s4, s5 = S[k, 0], S[k, 1], S[k, 2], S[k, 3], S[k, 4], S[k, 5]
        w0, w1, w2 = cross(s3, s4, s5, ch[k, 0], ch[k, 1], ch[k, 2])
        n0, n1, n2 = cross(ch[k, 0], ch[k, 1], ch[k, 2], s0, s1, s2)
        f0, f1, f2 = cm[k] * s0 + w0, cm[k] * s1 + w1, cm[k] * s2 + w2
        f3 = n0 + cI[k, 0, 0] * s3 + cI[k, 0, 1] * s4 + cI[k, 0, 2] * s5
        f4 = n1 + cI[k, 1, 0] * s3 + cI[k, 1, 1] * s4 + cI[k, 1, 2] * s5
        f5 = n2 + cI[k, 2, 0] * s3 + cI[k, 2, 1] * s4 + cI[k, 2, 2] * s5
        M[k, k] = s0 * f0 + s1 * f1 + s2 * f2 + s3 * f3 + s4 * f4 + s5 * f5 + model.armature[k]
        j = model.parent[k]
        while j >= 0:
            Mjk = S[j, 0] * f0 + S[j, 1] * f1 + S[j, 2] * f2
            Mjk += S[j, 3] * f3 + S[j, 4] * f4 + S[j, 5] * f5
            M[j, k] = Mjk
            M[k, j] = Mjk
            j = model.parent[j]
        lam = model.parent[k]
        if lam >= 0:
            cm[lam] += cm[k]
            for i in range(3):
                ch[lam, i] += ch[k, i]
                for j in range(3):
                    cI[lam, i, j] += cI[k, i, j]


@njit(inline="always", **JIT)
def body_forces(
    model: ChainModel, h: Array, I_O: Array, vel: Array, acc: Array, force: Array
) -> None:
    """The force each body needs for its motion: fₖ = Iₖ aₖ + vₖ ×* (Iₖ vₖ),

    with v ×* f = (ω × f_lin, v_O × f_lin + ω × f_ang) (Newton-Euler, world axes at O).

    Args:
        model: The chain (masses [kg]).
        h, I_O: Body inertias from :func:`body_inertias`, shapes (n, 3), (n, 3, 3).
        vel, acc: Body motions from :func:`joint_motions` (with gravity), shape (n, 6).
        force: Out: shape (n, 6) [N, N·m].
    """
    n = model.parent.shape[0]
    for k in range(n):
        m, h0, h1, h2 = model.mass[k], h[k, 0], h[k, 1], h[k, 2]
        v0, v1, v2, w0, w1, w2 = vel[k, 0], vel[k, 1], vel[k, 2], vel[k, 3], vel[k, 4], vel[k, 5]
        a0, a1, a2, b0, b1, b2 = acc[k, 0], acc[k, 1], acc[k, 2], acc[k, 3], acc[k, 4], acc[k, 5]
        # momentum I v = (m v_O + ω × h, h × v_O + I_O ω)
        x0, x1, x2 = cross(w0, w1, w2, h0, h1, h2)
        p0, p1, p2 = m * v0 + x0, m * v1 + x1, m * v2 + x2
        x0, x1, x2 = cross(h0, h1, h2, v0, v1, v2)
        y0, y1, y2 = mat3_vec(I_O[k], w0, w1, w2)
        L0, L1, L2 = x0 + y0, x1 + y1, x2 + y2
        # I a, the same map applied to the acceleration (a_O, α)
        x0, x1, x2 = cross(b0, b1, b2, h0, h1, h2)
        f0, f1, f2 = m * a0 + x0, m * a1 + x1, m * a2 + x2
        x0, x1, x2 = cross(h0, h1, h2, a0, a1, a2)
        y0, y1, y2 = mat3_vec(I_O[k], b0, b1, b2)
        f3, f4, f5 = x0 + y0, x1 + y1, x2 + y2
        # plus v ×* (I v) = (ω × p, v_O × p + ω × L)
        x0, x1, x2 = cross(w0, w1, w2, p0, p1, p2)
        force[k, 0], force[k, 1], force[k, 2] = f0 + x0, f1 + x1, f2 + x2
        x0, x1, x2 = cross(v0, v1, v2, p0, p1, p2)
        y0, y1, y2 = cross(w0, w1, w2, L0, L1, L2)
        force[k, 3], force[k, 4], force[k, 5] = f3 + x0 + y0, f4 + x1 + y1, f5 + x2 + y2


@njit(inline="always", **JIT)
def joint_torques(model: ChainModel, S: Array, a: Array, force: Array, tau: Array) -> None:
    """The backward pass of RNEA: f_λ += fₖ from the tip down, τₖ = Sₖ · fₖ + armatureₖ q̈ₖ.

    Args:
        model: The chain.
        S: Motion subspaces, shape (n, 6).
        a: Joint accelerations, shape (n,) [rad/s²] (for the armature term).
        force: Body forces from :func:`body_forces`; overwritten by the subtree sums, (n, 6).
        tau: Out: joint torques, shape (n,) [N·m].
    """
    n = model.parent.shape[0]
    for k in range(n - 1, -1, -1):
        tau[k] = model.armature[k] * a[k]
        for i in range(6):
            tau[k] += S[k, i] * force[k, i]
        lam = model.parent[k]
        if lam >= 0:
            for i in range(6):
                force[lam, i] += force[k, i]


@njit(inline="always", **JIT)
def rnea_forces(model: ChainModel, ws: Workspace, a: Array, tau: Array) -> None:
    """RNEA's passes after the body motions: :func:`body_forces`, then :func:`joint_torques`.

    Args:
        model: The chain.
        ws: Workspace with ``S``, ``h``, ``I_O``, ``vel`` and ``acc`` filled
            (:func:`joint_motions` with gravity); ``force`` is overwritten.
        a: Joint accelerations, shape (n,) [rad/s²].
        tau: Out: joint torques, shape (n,) [N·m].
    """
    body_forces(model, ws.h, ws.I_O, ws.vel, ws.acc, ws.force)
    joint_torques(model, ws.S, a, ws.force, tau)


@njit(inline="always", **JIT)
def pose_terms(model: ChainModel, q: Array, ws: Workspace) -> None:
    """Everything that depends on q alone: joint poses, motion subspaces, body inertias.

    Args:
        model: The chain.
        q: Joint positions, shape (n,) [rad or m].
        ws: Out: ``R``, ``p``, ``S``, ``h``, ``I_O``.
    """
    joint_placements(model, q, ws.R, ws.p)
    motion_subspaces(model, ws.R, ws.p, ws.S)
    body_inertias(model, ws.R, ws.p, ws.h, ws.I_O)


@njit(inline="always", **JIT)
def inverse_dynamics(
    model: ChainModel, q: Array, v: Array, a: Array, ws: Workspace, tau: Array
) -> None:
    """τ = M(q) a + C(q, v) v + G(q) by RNEA (Pinocchio's ``rnea``).

    Args:
        model: The chain.
        q, v, a: Joint positions, velocities, accelerations, shape (n,) [rad, rad/s, rad/s²].
        ws: Work arrays (all but ``M``, ``L``, frame terms are overwritten).
        tau: Out: shape (n,) [N·m].
    """
    pose_terms(model, q, ws)
    joint_motions(model, ws.S, v, a, True, ws.vel, ws.acc)
    rnea_forces(model, ws, a, tau)


@njit(inline="always", **JIT)
def mass_matrix(model: ChainModel, q: Array, ws: Workspace, M: Array) -> None:
    """M(q) by CRBA (Pinocchio's ``crba``, both triangles). Shapes: q (n,), M (n, n) [kg·m²]."""
    pose_terms(model, q, ws)
    crba(model, ws, M)


@njit(inline="always", **JIT)
def cholesky(M: Array, L: Array) -> bool:
    """M = L Lᵀ, L lower triangular (its upper part is set to 0). False if M is not positive
    definite (then L is incomplete).

    Args:
        M: Symmetric matrix, shape (n, n); only its lower triangle is read.
        L: Out: shape (n, n).
    """
    n = M.shape[0]
    for i in range(n):
        for j in range(n):
            L[i, j] = 0.0
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    return True


@njit(inline="always", **JIT)
def cholesky_solve(L: Array, b: Array, x: Array) -> None:
    """x = M⁻¹ b = L⁻ᵀ L⁻¹ b by forward then backward substitution (x may be b).

    Args:
        L: Lower Cholesky factor from :func:`cholesky`, shape (n, n).
        b: Right-hand side, shape (n,).
        x: Out: shape (n,).
    """
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@njit(inline="always", **JIT)
def cholesky_inverse(L: Array, Minv: Array) -> None:
    """M⁻¹ from M = L Lᵀ, one column at a time (column c solves M x = e_c).

    Args:
        L: Lower Cholesky factor, shape (n, n).
        Minv: Out: shape (n, n) [1/(kg·m²)].
    """
    n = L.shape[0]
    for c in range(n):
        for i in range(n):
            s = 1.0 if i == c else 0.0
            for k in range(i):
                s -= L[i, k] * Minv[k, c]
            Minv[i, c] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = Minv[i, c]
            for k in range(i + 1, n):
                s -= L[k, i] * Minv[k, c]
            Minv[i, c] = s / L[i, i]


__all__ = [
    "body_forces",
    "body_inertias",
    "cholesky",
    "cholesky_inverse",
    "cholesky_solve",
    "crba",
    "inverse_dynamics",
    "joint_torques",
    "mass_matrix",
    "pose_terms",
    "rnea_forces",
]
