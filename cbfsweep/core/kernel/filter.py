"""The safety filter as compiled code: the ECBF rows of every body–obstacle pair and the QP.

The rows (the formulas of :mod:`cbfsweep.core.barriers`, in the same order of operations):
for body sphere i (centre p_i, velocity ṗ_i = J_i v, nominal acceleration
p̈_i = J_i a_ref + J̇_i v) and obstacle j (centre c_j, constant velocity ċ_j), pair
k = j·n_bodies + i, with d = p_i − c_j and ḋ = ṗ_i − ċ_j,

    h = |d|² − r_m,k²,   ḣ = 2 dᵀ ḋ,   ḧ_nom = 2 |ḋ|² + 2 dᵀ p̈_i,
    A_k = 2 dᵀ J_i M⁻¹,  b_k = ḧ_nom + κ2 ḣ + κ1 h        (the row A_k τ_qp ≤ b_k).

The QP (the one of :class:`cbfsweep.core.cbf.SafetyFilter`, H = 2 I, c = 0):

    minimise |x|²  subject to  A x ≤ b,  x_j = 0 on the locked joints,

i.e. the projection of 0 onto a polyhedron of the free joints' torques. :func:`solve_filter`
takes the path of ``SafetyFilter.solve_batch``: x = 0 if every b ≥ 0; with one violated row
the closed form x_f = a_f b / |a_f|² (the same arithmetic, so the same bits), kept when every
row holds within :data:`ROW_SLACK`; otherwise the exact optimum by the dual active-set method
of Goldfarb and Idnani (:func:`active_set_solve`) where the Python path calls daqp. Its KKT
conditions, with one multiplier λ_k ≥ 0 per row:

    x_f = −Σ_k λ_k a_k,f,   A x ≤ b,   λ_k (b_k − a_k x) = 0.

Statuses are :class:`~cbfsweep.core.cbf.QpStatus`' values (:data:`INACTIVE`, :data:`ACTIVE`,
:data:`FAILED`); a failed QP leaves x = 0, as the Python path applies it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from numba import njit

Array = npt.NDArray[np.float64]
Index = npt.NDArray[np.int64]
Mask = npt.NDArray[np.bool_]

#: ``QpStatus.INACTIVE``: every row holds at x = 0.
INACTIVE = 0
#: ``QpStatus.ACTIVE``: the filter changed the torque.
ACTIVE = 1
#: ``QpStatus.FAILED``: no x satisfies the rows (or the method did not converge); x = 0.
FAILED = 2
#: ``cbf.ROW_SLACK``: a closed-form step is kept when a·x ≤ b + this for every row [m²/s²].
ROW_SLACK = 1e-9
#: ``cbf.INFEASIBLE_NORM2``: a violated row with |a_f|² ≤ this cannot be satisfied.
INFEASIBLE_NORM2 = 1e-20
#: A row is violated when a·x − b exceeds this times |b| + Σ|a_j x_j| (rounding of a·x − b).
VIOLATION_RTOL = 1e-13
#: A row depends on the active rows when the part of it outside their span is no longer than
#: this times its length.
DEPENDENT_RTOL = 1e-12
#: Active-set changes allowed per row and joint (Goldfarb–Idnani ends in far fewer).
MAX_CHANGES = 8


class FilterWork(NamedTuple):
    """Work and output arrays of the rows and the QP, for ``pairs`` rows and nv joints.

    Attributes:
        d: p_i − c_j of each pair [m], shape (pairs, 3).
        dd: |d|² [m²], shape (pairs,). h: The barriers h [m²], shape (pairs,).
        h_dot: ḣ [m²/s], shape (pairs,). h_ddot: ḧ_nom [m²/s²], shape (pairs,).
        A: The rows [m²/(N·m·s²)], shape (pairs, nv). b: Their bounds [m²/s²], shape (pairs,).
        sj: Work: 2 dᵀ J_i of one pair [m²/rad], shape (nv,).
        lam: Out: the multiplier λ_k of each row (0 off the active set) [(N·m)/(m²/s²)],
            shape (pairs,).
        active: The active rows in order, shape (nv,); ``n_active[0]`` of them are set.
        n_active: Out: the size of the active set, shape (1,).
        basis: Orthonormal rows spanning the active rows' free parts, shape (nv, nv).
        R: Upper triangular, a_{active[k]},f = Σ_{e ≤ k} R[e, k] basis[e], shape (nv, nv).
        z: Work: the step in x, shape (nv,). r: Work: R⁻¹ basis a_p, shape (nv,).
        y: Work: coefficients in the basis, shape (nv,).
    """

    d: Array
    dd: Array
    h: Array
    h_dot: Array
    h_ddot: Array
    A: Array
    b: Array
    sj: Array
    lam: Array
    active: Index
    n_active: Index
    basis: Array
    R: Array
    z: Array
    r: Array
    y: Array


def filter_work(nv: int, pairs: int) -> FilterWork:
    """Zeroed work arrays for ``pairs`` rows on ``nv`` joints (allocated once per run)."""
    return FilterWork(
        d=np.zeros((pairs, 3)),
        dd=np.zeros(pairs),
        h=np.zeros(pairs),
        h_dot=np.zeros(pairs),
        h_ddot=np.zeros(pairs),
        A=np.zeros((pairs, nv)),
        b=np.zeros(pairs),
        sj=np.zeros(nv),
        lam=np.zeros(pairs),
        active=np.zeros(nv, dtype=np.int64),
        n_active=np.zeros(1, dtype=np.int64),
        basis=np.zeros((nv, nv)),
        R=np.zeros((nv, nv)),
        z=np.zeros(nv),
        r=np.zeros(nv),
        y=np.zeros(nv),
    )


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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
    work: FilterWork,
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
        work: :func:`filter_work` for these pairs.
    """
    w = work
    pair_terms(p, p_dot, p_acc, centres, velocities, w.d, w.dd, w.h_dot, w.h_ddot)
    ecbf_bounds(w.dd, w.h_dot, w.h_ddot, r_m2, k1, k2, w.h, w.b)
    constraint_rows(w.d, J, M_inv, w.sj, w.A)


@njit(cache=True)
def closed_form_row(A: Array, b: Array, row: int, unlocked: Mask, x: Array, lam: Array) -> bool:
    """x_f = a_f · (b / |a_f|²) for one row a = A[row] (``SafetyFilter.solve_batch``'s
    arithmetic: |a_f|² summed from 0 over the free joints in order); x is 0 elsewhere.

    Args:
        A: Rows, shape (m, nv). b: Bounds, shape (m,). row: The violated row.
        unlocked: True for the free joints, shape (nv,).
        x: Out: τ_qp [N·m], shape (nv,); left 0 when the row cannot be satisfied.
        lam: Out: λ = −b / |a_f|² for the row, 0 for the others, shape (≥ m,).

    Returns:
        False when |a_f|² ≤ :data:`INFEASIBLE_NORM2` (no x satisfies the row).
    """
    nv = A.shape[1]
    for i in range(A.shape[0]):
        lam[i] = 0.0
    norm2 = 0.0
    for j in range(nv):
        x[j] = 0.0
        if unlocked[j]:
            norm2 = norm2 + A[row, j] * A[row, j]
    if norm2 <= INFEASIBLE_NORM2:
        return False
    scale = b[row] / norm2
    lam[row] = -scale
    for j in range(nv):
        if unlocked[j]:
            x[j] = A[row, j] * scale
    return True


@njit(cache=True)
def rows_hold(A: Array, b: Array, x: Array, slack: float) -> bool:
    """Every row a·x ≤ b + slack (a·x summed from column 0 in order, as ``barriers.matvec``)."""
    for i in range(A.shape[0]):
        s = A[i, 0] * x[0]
        for j in range(1, A.shape[1]):
            s = s + A[i, j] * x[j]
        if not s <= b[i] + slack:
            return False
    return True


@njit(cache=True)
def orthonormalise(A: Array, unlocked: Mask, work: FilterWork) -> None:
    """Gram–Schmidt (twice, which keeps the basis orthonormal to rounding) of the free parts
    of the active rows: a_{active[k]},f = Σ_{e ≤ k} R[e, k] basis[e] for k < n_active.

    Args:
        A: Rows, shape (m, nv). unlocked: Free joints, shape (nv,).
        work: Its ``active`` and ``n_active`` are read; ``basis`` and ``R`` written.
    """
    nv = A.shape[1]
    basis, R = work.basis, work.R
    for k in range(work.n_active[0]):
        row = work.active[k]
        for j in range(nv):
            basis[k, j] = A[row, j] if unlocked[j] else 0.0
        for e in range(k):
            R[e, k] = 0.0
        for _ in range(2):
            for e in range(k):
                c = 0.0
                for j in range(nv):
                    c += basis[e, j] * basis[k, j]
                R[e, k] += c
                for j in range(nv):
                    basis[k, j] -= c * basis[e, j]
        norm2 = 0.0
        for j in range(nv):
            norm2 += basis[k, j] * basis[k, j]
        R[k, k] = np.sqrt(norm2)
        for j in range(nv):
            basis[k, j] /= R[k, k]


@njit(cache=True)
def project_row(A: Array, p: int, unlocked: Mask, work: FilterWork) -> float:
    """The step of Goldfarb–Idnani for row p: z = −(a_p,f − Nr), the part of −a_p,f outside
    the active rows' span, and r = (N ᵀN)⁻¹Nᵀ a_p,f (N: the active rows' free parts as
    columns), so that moving x by t z and λ by (−t r, +t) keeps x = −Σ λ_k a_k,f.

    Args:
        A: Rows, shape (m, nv). p: The row. unlocked: Free joints, shape (nv,).
        work: Its ``basis`` and ``R`` (:func:`orthonormalise`); ``y``, ``r``, ``z`` written.

    Returns:
        |z|² and, in ``work.r[:n_active]``, r.
    """
    nv, q = A.shape[1], work.n_active[0]
    basis, R, y, r, z = work.basis, work.R, work.y, work.r, work.z
    for j in range(nv):
        z[j] = -A[p, j] if unlocked[j] else 0.0
    for sweep in range(2):  # twice, as in orthonormalise
        for e in range(q):
            c = 0.0
            for j in range(nv):
                c -= basis[e, j] * z[j]
            y[e] = c if sweep == 0 else y[e] + c
            for j in range(nv):
                z[j] += c * basis[e, j]
    for k in range(q - 1, -1, -1):  # R r = y
        s = y[k]
        for e in range(k + 1, q):
            s -= R[k, e] * r[e]
        r[k] = s / R[k, k]
    zz = 0.0
    for j in range(nv):
        zz += z[j] * z[j]
    return zz


@njit(cache=True)
def equality_optimum(A: Array, b: Array, work: FilterWork, x: Array) -> None:
    """The least-norm x with a_k x = b_k on the active rows, and their λ:
    Rᵀ y = b_S, x = basisᵀ y, λ_S = −R⁻¹ y (so x = −A_Sᵀ λ_S); negative λ from rounding
    are set to 0.

    Args:
        A: Rows, shape (m, nv). b: Bounds, shape (m,).
        work: ``basis``, ``R`` of the active rows; ``y`` and ``lam`` (active rows) written.
        x: Out: shape (nv,).
    """
    nv, q = A.shape[1], work.n_active[0]
    basis, R, y, lam = work.basis, work.R, work.y, work.lam
    for k in range(q):
        s = b[work.active[k]]
        for e in range(k):
            s -= R[e, k] * y[e]
        y[k] = s / R[k, k]
    for j in range(nv):
        s = 0.0
        for k in range(q):
            s += basis[k, j] * y[k]
        x[j] = s
    for k in range(q - 1, -1, -1):
        s = -y[k]
        for e in range(k + 1, q):
            s -= R[k, e] * lam[work.active[e]]
        lam[work.active[k]] = s / R[k, k]
    for k in range(q):
        if lam[work.active[k]] < 0.0:
            lam[work.active[k]] = 0.0


@njit(cache=True)
def most_violated(A: Array, b: Array, unlocked: Mask, x: Array, work: FilterWork) -> int:
    """The row outside the active set with the largest violation (a·x − b) / |a_f|, among
    those violated by more than rounding (:data:`VIOLATION_RTOL`); −1 if none.

    A violated row with a_f = 0 counts as infinitely violated. A NaN row is never chosen.
    """
    best, worst = -1, 0.0
    for i in range(A.shape[0]):
        skip = False
        for k in range(work.n_active[0]):
            skip = skip or work.active[k] == i
        if skip:
            continue
        ax, scale, norm2 = 0.0, abs(b[i]), 0.0
        for j in range(A.shape[1]):
            if unlocked[j]:
                ax += A[i, j] * x[j]
                scale += abs(A[i, j] * x[j])
                norm2 += A[i, j] * A[i, j]
        excess = ax - b[i]
        if excess > VIOLATION_RTOL * scale:
            score = excess / np.sqrt(norm2) if norm2 > INFEASIBLE_NORM2 else np.inf
            if best < 0 or score > worst:
                best, worst = i, score
    return best


@njit(cache=True)
def drop_active(work: FilterWork, k: int) -> None:
    """Remove the k-th active row (its λ becomes 0), keeping the others' order."""
    q = work.n_active[0]
    work.lam[work.active[k]] = 0.0
    for e in range(k, q - 1):
        work.active[e] = work.active[e + 1]
    work.n_active[0] = q - 1


@njit(cache=True)
def active_set_solve(A: Array, b: Array, unlocked: Mask, x: Array, work: FilterWork) -> int:
    """min |x|² s.t. A x ≤ b, x = 0 on the locked joints, by the dual method of Goldfarb and
    Idnani (H = I): from x = 0, add the most violated row p; step along z
    (:func:`project_row`) by t = min(t₂ = (a_p x − b_p)/|z|², t₁ = min_{r_k>0} λ_k/r_k);
    t₂: p joins the active set (x, λ then from :func:`equality_optimum`); t₁: the row of the
    ratio leaves. p depending on the active rows with no r_k > 0 proves no x satisfies them.

    Args:
        A: Rows, shape (m, nv). b: Bounds, shape (m,). unlocked: Free joints, shape (nv,).
        x: Out: τ_qp [N·m], shape (nv,). work: :func:`filter_work`; ``lam`` holds λ.

    Returns:
        :data:`ACTIVE` if some b < 0 else :data:`INACTIVE`; :data:`FAILED` (x = 0) when the
        rows cannot all hold, for non-finite input or past the iteration limit.
    """
    m, nv = A.shape
    w = work
    for j in range(nv):
        x[j] = 0.0
    for i in range(m):
        w.lam[i] = 0.0
    w.n_active[0] = 0
    changes = 0
    while changes <= MAX_CHANGES * (m + nv):
        p = most_violated(A, b, unlocked, x, w)
        if p < 0:
            return _final_status(A, b, unlocked, x, w)
        while changes <= MAX_CHANGES * (m + nv):
            changes += 1
            q = w.n_active[0]
            zz = project_row(A, p, unlocked, w)
            norm2 = 0.0
            for j in range(nv):
                norm2 += A[p, j] * A[p, j] if unlocked[j] else 0.0
            t1, drop = np.inf, -1
            for k in range(q):
                if w.r[k] > 0.0 and w.lam[w.active[k]] / w.r[k] < t1:
                    t1, drop = w.lam[w.active[k]] / w.r[k], k
            dependent = norm2 <= INFEASIBLE_NORM2 or zz <= DEPENDENT_RTOL**2 * norm2
            if dependent and drop < 0:
                return _failed(x, w)
            t = t1
            if not dependent:
                excess = -b[p]
                for j in range(nv):
                    excess += A[p, j] * x[j] if unlocked[j] else 0.0
                t = min(t1, max(excess, 0.0) / zz)
                for j in range(nv):
                    x[j] += t * w.z[j]
            for k in range(q):
                w.lam[w.active[k]] -= t * w.r[k]
            w.lam[p] += t
            if not dependent and t < t1:
                w.active[q] = p
                w.n_active[0] = q + 1
                orthonormalise(A, unlocked, w)
                equality_optimum(A, b, w, x)
                break
            drop_active(w, drop)
            orthonormalise(A, unlocked, w)
    return _failed(x, w)


@njit(cache=True)
def _failed(x: Array, work: FilterWork) -> int:
    """x = 0, λ = 0, no active row: :data:`FAILED`."""
    for j in range(x.shape[0]):
        x[j] = 0.0
    for i in range(work.lam.shape[0]):
        work.lam[i] = 0.0
    work.n_active[0] = 0
    return FAILED


@njit(cache=True)
def _final_status(A: Array, b: Array, unlocked: Mask, x: Array, work: FilterWork) -> int:
    """The status of an optimum x: :data:`FAILED` if x or a row is not finite (no row then
    excludes NaN), else :data:`ACTIVE` when some b < 0 (x ≠ 0) and :data:`INACTIVE`."""
    violated = False
    for i in range(A.shape[0]):
        if not np.isfinite(b[i]):
            return _failed(x, work)
        for j in range(A.shape[1]):
            if unlocked[j] and not np.isfinite(A[i, j]):
                return _failed(x, work)
        violated = violated or b[i] < 0.0
    for j in range(x.shape[0]):
        if not np.isfinite(x[j]):
            return _failed(x, work)
    return ACTIVE if violated else INACTIVE


@njit(cache=True)
def solve_filter(A: Array, b: Array, unlocked: Mask, x: Array, work: FilterWork) -> int:
    """τ_qp of one state and its status, by the path of ``SafetyFilter.solve_batch``.

    Every b ≥ 0: x = 0, :data:`INACTIVE`. One violated row (NaN counts as violated): the
    closed form (:func:`closed_form_row`), :data:`ACTIVE`, kept when it is the only row or
    every row holds within :data:`ROW_SLACK`; with |a_f|² ≤ :data:`INFEASIBLE_NORM2`,
    :data:`FAILED` if it is the only row. Otherwise :func:`active_set_solve` (daqp there).

    Args:
        A: The rows, shape (m, nv) [m²/(N·m·s²)]. b: Their bounds, shape (m,) [m²/s²].
        unlocked: True for the joints the filter may move, shape (nv,).
        x: Out: τ_qp [N·m], shape (nv,) (0 on the locked joints).
        work: :func:`filter_work` with at least m pairs; ``lam[:m]`` gets each row's λ (the
            closed form's λ = −b/|a_f|² too); the active set is the active-set path's.

    Returns:
        :data:`INACTIVE`, :data:`ACTIVE` or :data:`FAILED`.
    """
    m = A.shape[0]
    count, row = 0, -1
    for i in range(m):
        if not b[i] >= 0.0:
            count += 1
            if row < 0:
                row = i
    if count == 0:
        for j in range(x.shape[0]):
            x[j] = 0.0
        for i in range(m):
            work.lam[i] = 0.0
        work.n_active[0] = 0
        return INACTIVE
    if count == 1:
        work.n_active[0] = 0
        if closed_form_row(A, b, row, unlocked, x, work.lam):
            if m == 1 or rows_hold(A, b, x, ROW_SLACK):
                return ACTIVE
        elif m == 1:
            return FAILED
    return active_set_solve(A, b, unlocked, x, work)


__all__ = [
    "ACTIVE",
    "FAILED",
    "INACTIVE",
    "FilterWork",
    "active_set_solve",
    "barrier_rows",
    "body_motions",
    "closed_form_row",
    "constraint_rows",
    "ecbf_bounds",
    "filter_work",
    "obstacle_centres",
    "pair_terms",
    "solve_filter",
]
