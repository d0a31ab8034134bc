"""Compiled kinematics: joint poses, motion subspaces, joint motions and frame terms.

Every function is ``@njit(inline="always", **JIT)`` (:mod:`.jit`) with explicit loops: no ``@`` (it
would pull BLAS into the kernel) and no temporary arrays; each writes into arrays it is given
(see :mod:`.workspace`). numba inlines each into its caller: a call between compiled functions
that pass the model and workspace tuples costs more than most of these bodies (``state_terms``
takes 1.1 µs inlined, 1.7 µs with calls, for the UR10).

Spatial vectors are (linear, angular) 6-vectors in world axes at the world origin O: a body's
velocity (v_O, ω) gives the velocity of its point x as v_O + ω × x.

Shapes: n joints, f frames; q, v, a have shape (n,) [rad or m, per joint kind].
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from .jit import JIT
from .model import REVOLUTE, ChainModel, FrameSet

Array = npt.NDArray[np.float64]


@njit(inline="always", **JIT)
def cross(
    a0: float, a1: float, a2: float, b0: float, b1: float, b2: float
) -> tuple[float, float, float]:
    """a × b of two 3-vectors given by components (no array is made)."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(inline="always", **JIT)
def mat3_vec(A: Array, x0: float, x1: float, x2: float) -> tuple[float, float, float]:
    """A x of a 3×3 array and a 3-vector given by components (no array is made)."""
    return (
        A[0, 0] * x0 + A[0, 1] * x1 + A[0, 2] * x2,
        A[1, 0] * x0 + A[1, 1] * x1 + A[1, 2] * x2,
        A[2, 0] * x0 + A[2, 1] * x1 + A[2, 2] * x2,
    )


@njit(inline="always", **JIT)
def joint_placements(model: ChainModel, q: Array, R: Array, p: Array) -> None:
    """World pose of every joint frame: ⁰Mₖ = ⁰M_λ(k) · Mₖ^placement · X_J(qₖ).

    X_J(q) = (exp([u]× q), 0) for a revolute joint about u (Rodrigues:
    exp([u]× q) = cos q·1 + sin q·[u]× + (1 − cos q)·u uᵀ), (1, u q) for a prismatic one.

    Args:
        model: The chain.
        q: Joint positions [rad or m], shape (n,).
        R: Out: world rotation of each joint frame, shape (n, 3, 3).
        p: Out: world position of each joint origin [m], shape (n, 3).
    """
    for k in range(model.parent.shape[0]):
        lam = model.parent[k]
        Rp = model.placement_rotation[k]
        pp = model.placement_translation[k]
        for i in range(3):
            if lam < 0:
                p[k, i] = pp[i]
                for j in range(3):
                    R[k, i, j] = Rp[i, j]
            else:
                p[k, i] = (
                    p[lam, i] + R[lam, i, 0] * pp[0] + R[lam, i, 1] * pp[1] + R[lam, i, 2] * pp[2]
                )
                for j in range(3):
                    R[k, i, j] = (
                        R[lam, i, 0] * Rp[0, j] + R[lam, i, 1] * Rp[1, j] + R[lam, i, 2] * Rp[2, j]
                    )
        u = model.axis[k]
        if model.kind[k] == REVOLUTE:
            c = np.cos(q[k])
            s = np.sin(q[k])
            t = 1.0 - c
            e00, e01, e02 = (
                c + t * u[0] * u[0],
                t * u[0] * u[1] - s * u[2],
                t * u[0] * u[2] + s * u[1],
            )
            e10, e11, e12 = (
                t * u[1] * u[0] + s * u[2],
                c + t * u[1] * u[1],
                t * u[1] * u[2] - s * u[0],
            )
            e20, e21, e22 = (
                t * u[2] * u[0] - s * u[1],
                t * u[2] * u[1] + s * u[0],
                c + t * u[2] * u[2],
            )
            for i in range(3):
                r0, r1, r2 = R[k, i, 0], R[k, i, 1], R[k, i, 2]
                R[k, i, 0] = r0 * e00 + r1 * e10 + r2 * e20
                R[k, i, 1] = r0 * e01 + r1 * e11 + r2 * e21
                R[k, i, 2] = r0 * e02 + r1 * e12 + r2 * e22
        else:
            for i in range(3):
                p[k, i] += (R[k, i, 0] * u[0] + R[k, i, 1] * u[1] + R[k, i, 2] * u[2]) * q[k]


@njit(inline="always", **JIT)
def motion_subspaces(model: ChainModel, R: Array, p: Array, S: Array) -> None:
    """Each joint's motion per unit velocity, world axes at O: Sₖ = (pₖ × aₖ, aₖ) or (aₖ, 0).

    aₖ = ⁰Rₖ u is the joint's world axis. A revolute joint turns the body about the line
    through pₖ along aₖ, so the body point at O moves with aₖ × (O − pₖ) = pₖ × aₖ; a prismatic
    joint translates it along aₖ.

    Args:
        model: The chain.
        R, p: Joint poses from :func:`joint_placements`, shapes (n, 3, 3), (n, 3) [m].
        S: Out: shape (n, 6), [m/rad, 1] for revolute, [1, 0] for prismatic joints.
    """
    for k in range(model.parent.shape[0]):
        u = model.axis[k]
        a0, a1, a2 = mat3_vec(R[k], u[0], u[1], u[2])
        if model.kind[k] == REVOLUTE:
            S[k, 0], S[k, 1], S[k, 2] = cross(p[k, 0], p[k, 1], p[k, 2], a0, a1, a2)
            S[k, 3], S[k, 4], S[k, 5] = a0, a1, a2
        else:
            S[k, 0], S[k, 1], S[k, 2] = a0, a1, a2
            S[k, 3], S[k, 4], S[k, 5] = 0.0, 0.0, 0.0


@njit(inline="always", **JIT)
def joint_motions(
    model: ChainModel, S: Array, v: Array, a: Array, with_gravity: bool, vel: Array, acc: Array
) -> None:
    """Body velocities and accelerations, world axes at O (the forward pass of RNEA).

        vₖ = v_λ + Sₖ q̇ₖ,    aₖ = a_λ + Sₖ q̈ₖ + vₖ ×ₘ Sₖ q̇ₖ,

    with v ×ₘ m = (ω × m_lin + v_O × m_ang, ω × m_ang) (Ṡₖ = v_λ ×ₘ Sₖ: the axis is fixed in
    the parent body). The base moves with v = 0 and a = (−g, 0) when ``with_gravity`` (gravity
    as an upward acceleration of the world, so the forces include the weights), a = 0 otherwise.

    Args:
        model: The chain.
        S: Motion subspaces from :func:`motion_subspaces`, shape (n, 6).
        v, a: Joint velocities and accelerations, shape (n,) [rad/s, rad/s² or m/s, m/s²].
        with_gravity: Whether the base accelerates by −g.
        vel, acc: Out: shapes (n, 6) [m/s, rad/s] and [m/s², rad/s²].
    """
    g = model.gravity
    for k in range(model.parent.shape[0]):
        lam = model.parent[k]
        for i in range(6):
            vel[k, i] = (vel[lam, i] if lam >= 0 else 0.0) + S[k, i] * v[k]
            if lam >= 0:
                acc[k, i] = acc[lam, i] + S[k, i] * a[k]
            elif with_gravity and i < 3:
                acc[k, i] = -g[i] + S[k, i] * a[k]
            else:
                acc[k, i] = S[k, i] * a[k]
        m0, m1, m2 = S[k, 0] * v[k], S[k, 1] * v[k], S[k, 2] * v[k]
        n0, n1, n2 = S[k, 3] * v[k], S[k, 4] * v[k], S[k, 5] * v[k]
        w0, w1, w2 = vel[k, 3], vel[k, 4], vel[k, 5]
        c0, c1, c2 = cross(w0, w1, w2, m0, m1, m2)
        d0, d1, d2 = cross(vel[k, 0], vel[k, 1], vel[k, 2], n0, n1, n2)
        e0, e1, e2 = cross(w0, w1, w2, n0, n1, n2)
        acc[k, 0] += c0 + d0
        acc[k, 1] += c1 + d1
        acc[k, 2] += c2 + d2
        acc[k, 3] += e0
        acc[k, 4] += e1
        acc[k, 5] += e2


@njit(inline="always", **JIT)
def frame_positions(frames: FrameSet, R: Array, p: Array, out: Array) -> None:
    """World position of each frame: x = pⱼ + ⁰Rⱼ · x_local (x_local alone on the world).

    Args:
        frames: The frames.
        R, p: Joint poses from :func:`joint_placements`, shapes (n, 3, 3), (n, 3) [m].
        out: Out: shape (f, 3) [m].
    """
    for i in range(frames.joint.shape[0]):
        j = frames.joint[i]
        x = frames.p[i]
        for r in range(3):
            if j < 0:
                out[i, r] = x[r]
            else:
                out[i, r] = p[j, r] + R[j, r, 0] * x[0] + R[j, r, 1] * x[1] + R[j, r, 2] * x[2]


@njit(inline="always", **JIT)
def frame_jacobian(
    model: ChainModel, frames: FrameSet, i: int, S: Array, frame_p: Array, J: Array
) -> None:
    """Jacobian of frame i, LOCAL_WORLD_ALIGNED: ẋ = J[:3] v, ω = J[3:] v.

    Column k, for each joint k on the path from the frame's joint to the root:
    J[:3, k] = Sₖ_lin + Sₖ_ang × x (the velocity of the body point at x), J[3:, k] = Sₖ_ang;
    every other column is zero.

    Args:
        model, frames: The chain and frames.
        i: Which frame.
        S: Motion subspaces, shape (n, 6).
        frame_p: Frame positions from :func:`frame_positions`, shape (f, 3) [m].
        J: Out: shape (6, n), [m/rad or 1] above, [1 or 0] below.
    """
    n = model.parent.shape[0]
    for r in range(6):
        for k in range(n):
            J[r, k] = 0.0
    x0, x1, x2 = frame_p[i, 0], frame_p[i, 1], frame_p[i, 2]
    k = frames.joint[i]
    while k >= 0:
        c0, c1, c2 = cross(S[k, 3], S[k, 4], S[k, 5], x0, x1, x2)
        J[0, k] = S[k, 0] + c0
        J[1, k] = S[k, 1] + c1
        J[2, k] = S[k, 2] + c2
        J[3, k] = S[k, 3]
        J[4, k] = S[k, 4]
        J[5, k] = S[k, 5]
        k = model.parent[k]


@njit(inline="always", **JIT)
def frame_classical_acceleration(
    frames: FrameSet, i: int, vel: Array, acc: Array, frame_p: Array, out: Array
) -> None:
    """Classical acceleration of frame i's origin: ẍ = a_O + α × x + ω × (v_O + ω × x).

    From ẋ = v_O + ω × x (world axes, fixed O). With zero joint acceleration and no gravity in
    ``acc`` (``joint_motions(..., a=0, with_gravity=False)``) this is the drift J̇v.

    Args:
        frames: The frames.
        i: Which frame.
        vel, acc: Body motions from :func:`joint_motions`, shape (n, 6).
        frame_p: Frame positions, shape (f, 3) [m].
        out: Out: shape (3,) [m/s²].
    """
    j = frames.joint[i]
    if j < 0:
        out[0], out[1], out[2] = 0.0, 0.0, 0.0
        return
    x0, x1, x2 = frame_p[i, 0], frame_p[i, 1], frame_p[i, 2]
    w0, w1, w2 = vel[j, 3], vel[j, 4], vel[j, 5]
    c0, c1, c2 = cross(w0, w1, w2, x0, x1, x2)
    d0, d1, d2 = cross(w0, w1, w2, vel[j, 0] + c0, vel[j, 1] + c1, vel[j, 2] + c2)
    e0, e1, e2 = cross(acc[j, 3], acc[j, 4], acc[j, 5], x0, x1, x2)
    out[0] = acc[j, 0] + e0 + d0
    out[1] = acc[j, 1] + e1 + d1
    out[2] = acc[j, 2] + e2 + d2


__all__ = [
    "cross",
    "frame_classical_acceleration",
    "frame_jacobian",
    "frame_positions",
    "joint_motions",
    "joint_placements",
    "mat3_vec",
    "motion_subspaces",
]
