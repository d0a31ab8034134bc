"""The ECBF rows of every body–obstacle pair as compiled code (:mod:`cbfsweep.core.barriers`'
formulas, in the same order of operations, so the same inputs give the same bits).

For body sphere i (centre p_i, velocity ṗ_i = J_i v, nominal acceleration
p̈_i = J_i a_ref + J̇_i v) and obstacle j (centre c_j(t), constant velocity ċ_j), pair
k = j·n_bodies + i, with d = p_i − c_j and ḋ = ṗ_i − ċ_j:

    h = |d|² − r_m,k²,   ḣ = 2 dᵀ ḋ,   ḧ_nom = 2 |ḋ|² + 2 dᵀ p̈_i,
    A_k = 2 dᵀ J_i M⁻¹,  b_k = ḧ_nom + κ2 ḣ + κ1 h        (the row A_k τ_qp ≤ b_k).

:func:`barrier_rows` fills a :class:`RowWork`; :mod:`.filter` solves the QP of its rows.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from numba import njit

from .jit import JIT

Array = npt.NDArray[np.float64]


class RowWork(NamedTuple):
    """The rows of ``pairs`` body–obstacle pairs on nv joints, and their work arrays.

    Attributes:
        d: p_i − c_j of each pair [m], shape (pairs, 3).
        dd: |d|² [m²], shape (pairs,). h: The barriers h [m²], shape (pairs,).
        h_dot: ḣ [m²/s], shape (pairs,). h_ddot: ḧ_nom [m²/s²], shape (pairs,).
        A: The rows [m²/(N·m·s²)], shape (pairs, nv). b: Their bounds [m²/s²], shape (pairs,).
        sj: Work: 2 dᵀ J_i of one pair [m²/rad], shape (nv,).
    """

    d: Array
    dd: Array
    h: Array
    h_dot: Array
    h_ddot: Array
    A: Array
    b: Array
    sj: Array


def row_work(nv: int, pairs: int) -> RowWork:
    """Zeroed arrays for ``pairs`` rows on ``nv`` joints (allocated once per run)."""
    return RowWork(
        d=np.zeros((pairs, 3)),
        dd=np.zeros(pairs),
        h=np.zeros(pairs),
        h_dot=np.zeros(pairs),
        h_ddot=np.zeros(pairs),
        A=np.zeros((pairs, nv)),
        b=np.zeros(pairs),
        sj=np.zeros(nv),
    )


@njit(**JIT)
def obstacle_centres(centre: Array, velocity: Array, t0: Array, t: float, out: Array) -> None:
    """c_j(t) = c_j + ċ_j (t − t0_j) (``MovingSphere.centres``).

    Args:
        centre: c_j, each obstacle's centre at its t0 [m], shape (obstacles, 3).
        velocity: ċ_j [m/s], shape (obstacles, 3). t0: t0_j [s], shape (obstacles,).
        t: Time [s].
        out: Out: c_j(t) [m], shape (obstacles, 3).
    """
    for j in range(centre.shape[0]):
        dt = t - t0[j]
        for c in range(3):
            out[j, c] = centre[j, c] + dt * velocity[j, c]


@njit(**JIT)
def body_motions(
    J: Array, drift: Array, v: Array, a_ref: Array, p_dot: Array, p_acc: Array
) -> None:
    """ṗ_i = J_i v and p̈_i,nom = J_i a_ref + J̇_i v of each body sphere i.

    Args:
        J: Each sphere's world-aligned Jacobian, linear rows first [m/rad], shape (bodies, ≥3, nv).
        drift: J̇_i v [m/s²], shape (bodies, 3).
        v: Joint velocities [rad/s], shape (nv,). a_ref: Reference accelerations [rad/s²], (nv,).
        p_dot: Out: ṗ_i [m/s], shape (bodies, 3). p_acc: Out: p̈_i,nom [m/s²], shape (bodies, 3).
    """
    for i in range(p_dot.shape[0]):
        for c in range(3):
            w = 0.0
            a = 0.0
            for j in range(v.shape[0]):
                w += J[i, c, j] * v[j]
                a += J[i, c, j] * a_ref[j]
            p_dot[i, c] = w
            p_acc[i, c] = a + drift[i, c]


@njit(**JIT)
def pair_terms(
    p: Array,
    p_dot: Array,
    p_acc: Array,
    centres: Array,
    velocities: Array,
    d: Array,
    dd: Array,
    h_dot: Array,
    h_ddot: Array,
) -> None:
    """d = p_i − c_j, |d|², ḣ = 2 dᵀḋ and ḧ_nom = 2|ḋ|² + 2 dᵀp̈_i of every pair
    k = j·n_bodies + i (``barriers.pair_terms``, sums in its order).

    Args:
        p, p_dot, p_acc: Each sphere's centre [m], velocity [m/s] and nominal acceleration
            [m/s²], shape (bodies, 3).
        centres: c_j [m], shape (obstacles, 3). velocities: ċ_j [m/s], shape (obstacles, 3).
        d: Out: [m], shape (pairs, 3). dd: Out: [m²], shape (pairs,).
        h_dot: Out: [m²/s], shape (pairs,). h_ddot: Out: [m²/s²], shape (pairs,).
    """
    n_bodies = p.shape[0]
    for j in range(centres.shape[0]):
        for i in range(n_bodies):
            k = j * n_bodies + i
            d0, d1, d2 = p[i, 0] - centres[j, 0], p[i, 1] - centres[j, 1], p[i, 2] - centres[j, 2]
            w0 = p_dot[i, 0] - velocities[j, 0]
            w1 = p_dot[i, 1] - velocities[j, 1]
            w2 = p_dot[i, 2] - velocities[j, 2]
            a0, a1, a2 = p_acc[i, 0], p_acc[i, 1], p_acc[i, 2]
            d[k, 0], d[k, 1], d[k, 2] = d0, d1, d2
            dd[k] = d0 * d0 + d1 * d1 + d2 * d2
            h_dot[k] = 2.0 * (d0 * w0 + d1 * w1 + d2 * w2)
            h_ddot[k] = 2.0 * ((w0 * w0 + w1 * w1 + w2 * w2) + (d0 * a0 + d1 * a1 + d2 * a2))


@njit(**JIT)
def ecbf_bounds(
    dd: Array, h_dot: Array, h_ddot: Array, r_m2: Array, k1: float, k2: float, h: Array, b: Array
) -> None:
    """h = |d|² − r_m² and b = ḧ_nom + κ2 ḣ + κ1 h of every pair (``barriers.ecbf_bounds``).

    Args:
        dd, h_dot, h_ddot: From :func:`pair_terms`, shape (pairs,).
        r_m2: (r_i + r_j + r_pad)² of each pair [m²], shape (pairs,).
        k1: Gain on h [1/s²]. k2: Gain on ḣ [1/s].
        h: Out: [m²], shape (pairs,). b: Out: [m²/s²], shape (pairs,).
    """
    for k in range(dd.shape[0]):
        h[k] = dd[k] - r_m2[k]
        b[k] = h_ddot[k] + k2 * h_dot[k] + k1 * h[k]


@njit(**JIT)
def constraint_rows(d: Array, J: Array, M_inv: Array, sj: Array, A: Array) -> None:
    """A_k = 2 d_kᵀ J_i M⁻¹ of every pair k = j·n_bodies + i (``barriers.constraint_rows``,
    sums in its order: s = d + d, sj = s₀J₀ + s₁J₁ + s₂J₂, A = Σ_c sj_c M⁻¹[c, :]).

    Args:
        d: p_i − c_j [m], shape (pairs, 3).
        J: Each sphere's world-aligned Jacobian, linear rows first [m/rad], shape (bodies, ≥3, nv).
        M_inv: M(q)⁻¹ [1/(kg·m²)], shape (nv, nv).
        sj: Work, shape (nv,).
        A: Out: [m²/(N·m·s²)], shape (pairs, nv).
    """
    n_bodies = J.shape[0]
    nv = M_inv.shape[0]
    for k in range(d.shape[0]):
        i = k % n_bodies
        s0, s1, s2 = d[k, 0] + d[k, 0], d[k, 1] + d[k, 1], d[k, 2] + d[k, 2]
        for c in range(nv):
            sj[c] = s0 * J[i, 0, c] + s1 * J[i, 1, c] + s2 * J[i, 2, c]
        for c in range(nv):
            a = sj[0] * M_inv[0, c]
            for r in range(1, nv):
                a = a + sj[r] * M_inv[r, c]
            A[k, c] = a


@njit(**JIT)
def barrier_rows(
    p: Array,
    p_dot: Array,
    p_acc: Array,
    J: Array,
    M_inv: Array,
    centres: Array,
    velocities: Array,
    r_m2: Array,
    k1: float,
    k2: float,
    work: RowWork,
) -> None:
    """The rows A τ_qp ≤ b of every pair at one state, into ``work.A`` and ``work.b`` (and
    ``work.d``, ``dd``, ``h``, ``h_dot``, ``h_ddot``): :func:`pair_terms`, :func:`ecbf_bounds`,
    :func:`constraint_rows`.

    Args:
        p, p_dot, p_acc: Each body sphere's centre [m], velocity J_i v [m/s] and nominal
            acceleration J_i a_ref + J̇_i v [m/s²] (:func:`body_motions`), shape (bodies, 3).
        J: The spheres' world-aligned Jacobians [m/rad], shape (bodies, ≥3, nv).
        M_inv: M(q)⁻¹ [1/(kg·m²)], shape (nv, nv).
        centres: c_j(t) [m], shape (obstacles, 3). velocities: ċ_j [m/s], (obstacles, 3).
        r_m2: (r_i + r_j + r_pad)² [m²], shape (pairs,) with pairs = obstacles·bodies.
        k1: Gain on h [1/s²]. k2: Gain on ḣ [1/s].
        work: :func:`row_work` for these pairs.
    """
    w = work
    pair_terms(p, p_dot, p_acc, centres, velocities, w.d, w.dd, w.h_dot, w.h_ddot)
    ecbf_bounds(w.dd, w.h_dot, w.h_ddot, r_m2, k1, k2, w.h, w.b)
    constraint_rows(w.d, J, M_inv, w.sj, w.A)


__all__ = [
    "RowWork",
    "barrier_rows",
    "body_motions",
    "constraint_rows",
    "ecbf_bounds",
    "obstacle_centres",
    "pair_terms",
    "row_work",
]
