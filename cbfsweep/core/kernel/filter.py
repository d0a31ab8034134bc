"""The safety filter's QP as compiled code: the path of :class:`cbfsweep.core.cbf.SafetyFilter`.

The QP of one state (H = 2 I, c = 0), on the rows A x ≤ b of :mod:`.barriers`:

    minimise |x|²  subject to  A x ≤ b,  x_j = 0 on the locked joints,

i.e. the projection of 0 onto a polyhedron of the free joints' torques. :func:`solve_filter`
takes the path of ``SafetyFilter.solve_batch``: x = 0 if every b ≥ 0; with one violated row
the closed form x_f = a_f b / |a_f|² (the same arithmetic, so the same bits), kept when every
row holds within :data:`ROW_SLACK`; otherwise the exact optimum by the dual active-set method
of Goldfarb and Idnani (:func:`active_set_solve`) where the Python path calls daqp. Its KKT
conditions, with one multiplier λ_k ≥ 0 per row:

    x_f = −Σ_k λ_k a_k,f,   A x ≤ b,   λ_k (b_k − a_k x) = 0.

The inertia metric, min x_fᵀ W x_f with W = (M⁻¹)_ff (``qp_metric = "inertia"``), is the
same path on whitened torques (:func:`solve_filter_inertia`, ``SafetyFilter`` with
``metric="inertia"``): W = L Lᵀ, u = Lᵀ x_f, rows Ãᵀ = L⁻¹ A_fᵀ, then x_f = L⁻ᵀ u.

Statuses are :class:`~cbfsweep.core.cbf.QpStatus`' values (:data:`INACTIVE`, :data:`ACTIVE`,
:data:`FAILED`); a failed QP leaves x = 0, as the Python path applies it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from numba import njit

from .dynamics import cholesky
from .jit import JIT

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
    """Work and output arrays of the QP of ``pairs`` rows on nv joints.

    Attributes:
        lam: Out: the multiplier λ_k of each row (0 off the active set) [(N·m)/(m²/s²)],
            shape (pairs,).
        active: The active rows in order, shape (nv,); ``n_active[0]`` of them are set.
        n_active: Out: the size of the active set, shape (1,).
        basis: Orthonormal rows spanning the active rows' free parts, shape (nv, nv).
        R: Upper triangular, a_{active[k]},f = Σ_{e ≤ k} R[e, k] basis[e], shape (nv, nv).
        z: Work: the step in x, shape (nv,). r: Work: R⁻¹ basis a_p, shape (nv,).
        y: Work: coefficients in the basis, shape (nv,).
        free: The free joints' indices (the inertia metric), shape (nv,); the first n_f set.
        W: (M⁻¹)_ff in its top-left n_f × n_f block [1/(kg·m²)], shape (nv, nv).
        L: Its lower Cholesky factor, W = L Lᵀ, in the same block, shape (nv, nv).
        A_w: The whitened rows Ã = A_f L⁻ᵀ in the first n_f columns, 0 after, (pairs, nv).
        whitened: True on the first n_f entries of u, shape (nv,).
        u: The whitened torques Lᵀ x_f, shape (nv,).
    """

    lam: Array
    active: Index
    n_active: Index
    basis: Array
    R: Array
    z: Array
    r: Array
    y: Array
    free: Index
    W: Array
    L: Array
    A_w: Array
    whitened: Mask
    u: Array


def filter_work(nv: int, pairs: int) -> FilterWork:
    """Zeroed work arrays for ``pairs`` rows on ``nv`` joints (allocated once per run)."""
    return FilterWork(
        lam=np.zeros(pairs),
        active=np.zeros(nv, dtype=np.int64),
        n_active=np.zeros(1, dtype=np.int64),
        basis=np.zeros((nv, nv)),
        R=np.zeros((nv, nv)),
        z=np.zeros(nv),
        r=np.zeros(nv),
        y=np.zeros(nv),
        free=np.zeros(nv, dtype=np.int64),
        W=np.zeros((nv, nv)),
        L=np.zeros((nv, nv)),
        A_w=np.zeros((pairs, nv)),
        whitened=np.zeros(nv, dtype=np.bool_),
        u=np.zeros(nv),
    )


@njit(**JIT)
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


@njit(**JIT)
def rows_hold(A: Array, b: Array, x: Array, slack: float) -> bool:
    """Every row a·x ≤ b + slack (a·x summed from column 0 in order, as ``barriers.matvec``)."""
    for i in range(A.shape[0]):
        s = A[i, 0] * x[0]
        for j in range(1, A.shape[1]):
            s = s + A[i, j] * x[j]
        if not s <= b[i] + slack:
            return False
    return True


@njit(**JIT)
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


@njit(**JIT)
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


@njit(**JIT)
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


@njit(**JIT)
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


@njit(**JIT)
def drop_active(work: FilterWork, k: int) -> None:
    """Remove the k-th active row (its λ becomes 0), keeping the others' order."""
    q = work.n_active[0]
    work.lam[work.active[k]] = 0.0
    for e in range(k, q - 1):
        work.active[e] = work.active[e + 1]
    work.n_active[0] = q - 1


@njit(**JIT)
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
            dependent = dependent or q == nv  # nv active rows span every x (no room for more)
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


@njit(**JIT)
def _failed(x: Array, work: FilterWork) -> int:
    """x = 0, λ = 0, no active row: :data:`FAILED`."""
    for j in range(x.shape[0]):
        x[j] = 0.0
    for i in range(work.lam.shape[0]):
        work.lam[i] = 0.0
    work.n_active[0] = 0
    return FAILED


@njit(**JIT)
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


@njit(**JIT)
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


@njit(**JIT)
def whiten_rows(A: Array, unlocked: Mask, M_inv: Array, work: FilterWork) -> int:
    """W = (M⁻¹)_ff = L Lᵀ on the free joints f (in order), and the whitened rows
    Ã_k = L⁻¹ a_k,f (forward substitution) into ``work.A_w``; ``work.whitened`` marks the
    first n_f entries of u.

    Args:
        A: Rows, shape (m, nv). unlocked: Free joints, shape (nv,).
        M_inv: M(q)⁻¹ [1/(kg·m²)], shape (nv, nv). work: Out: ``free``, ``W``, ``L``,
            ``A_w``, ``whitened``.

    Returns:
        n_f, or −1 when W is not positive definite (or not finite).
    """
    nv = A.shape[1]
    nf = 0
    for j in range(nv):
        work.whitened[j] = False
        if unlocked[j]:
            work.free[nf] = j
            nf += 1
    for i in range(nf):
        work.whitened[i] = True
        for j in range(nf):
            work.W[i, j] = M_inv[work.free[i], work.free[j]]
    if not cholesky(work.W[:nf, :nf], work.L[:nf, :nf]):
        return -1
    L, A_w = work.L, work.A_w
    for k in range(A.shape[0]):
        for i in range(nf):
            s = A[k, work.free[i]]
            for e in range(i):
                s -= L[i, e] * A_w[k, e]
            A_w[k, i] = s / L[i, i]
        for i in range(nf, nv):
            A_w[k, i] = 0.0
    return nf


@njit(**JIT)
def solve_filter_inertia(
    A: Array, b: Array, unlocked: Mask, M_inv: Array, x: Array, work: FilterWork
) -> int:
    """τ_qp of one state with the inertia metric: min x_fᵀ (M⁻¹)_ff x_f s.t. A x ≤ b, x = 0
    on the locked joints (``SafetyFilter._solve_batch_inertia``): x = 0 if every b ≥ 0, else
    :func:`whiten_rows`, :func:`solve_filter` on Ã u ≤ b, and x_f = L⁻ᵀ u (back
    substitution). One violated row gives x_f = W⁻¹ a_fᵀ b / (a_f W⁻¹ a_fᵀ).

    Args:
        A: The rows, shape (m, nv) [m²/(N·m·s²)]. b: Their bounds, shape (m,) [m²/s²].
        unlocked: True for the joints the filter may move, shape (nv,).
        M_inv: M(q)⁻¹ [1/(kg·m²)], shape (nv, nv).
        x: Out: τ_qp [N·m], shape (nv,) (0 unless the status is :data:`ACTIVE`).
        work: :func:`filter_work`; ``lam[:m]`` gets each row's λ (those of the whitened QP,
            which are the metric's).

    Returns:
        :data:`INACTIVE`, :data:`ACTIVE` or :data:`FAILED` (W not positive definite too).
    """
    woke = False
    for i in range(b.shape[0]):
        woke = woke or not b[i] >= 0.0
    if not woke:
        return solve_filter(A, b, unlocked, x, work)  # x = 0, INACTIVE
    nf = whiten_rows(A, unlocked, M_inv, work)
    if nf < 0:
        return _failed(x, work)
    status = solve_filter(work.A_w, b, work.whitened, work.u, work)
    L, u = work.L, work.u
    for j in range(x.shape[0]):
        x[j] = 0.0
    if status != ACTIVE:
        return status
    for i in range(nf - 1, -1, -1):
        s = u[i]
        for e in range(i + 1, nf):
            s -= L[e, i] * x[work.free[e]]
        x[work.free[i]] = s / L[i, i]
    return status


@njit(**JIT)
def solve_filter_metric(
    A: Array, b: Array, unlocked: Mask, inertia: bool, M_inv: Array, x: Array, work: FilterWork
) -> int:
    """:func:`solve_filter_inertia` when ``inertia`` (``qp_metric = "inertia"``), else
    :func:`solve_filter` (the identity metric; ``M_inv`` unused). Arguments as theirs."""
    if inertia:
        return solve_filter_inertia(A, b, unlocked, M_inv, x, work)
    return solve_filter(A, b, unlocked, x, work)


__all__ = [
    "ACTIVE",
    "FAILED",
    "INACTIVE",
    "FilterWork",
    "active_set_solve",
    "closed_form_row",
    "filter_work",
    "rows_hold",
    "solve_filter",
    "solve_filter_inertia",
    "solve_filter_metric",
    "whiten_rows",
]
