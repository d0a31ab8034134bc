"""The safety filter: build the ECBF QP, then solve it (the only module that imports qpsolvers
and daqp).

The QP of one control step, in our names (H, c, G, h_qp, A_eq, b_eq):

    minimise    ½ xᵀ H x + cᵀ x        with c = 0 and H = 2 I (``qp_metric = "identity"``,
                                        |τ_qp|²) or H = 2 M⁻¹ (``"inertia"``, τ_qpᵀ M⁻¹ τ_qp)
    subject to  a·x ≤ b                 (the ECBF row, see :mod:`cbfsweep.core.barriers`)
                x[locked] = 0           (wrist lock, optional)
                τ_nom − x ∈ [−τ_max, τ_max]   (effort limits, optional)

With only the ECBF row and the lock, the identity metric's QP has the exact solution (on the
free joints f) x_f = 0 if b ≥ 0, else x_f = a_f · b / |a_f|², and x = 0 on the locked joints.
It is infeasible exactly when b < 0 and a_f = 0.

The inertia metric is the identity's QP in whitened torques: with W = (M⁻¹)_ff = L Lᵀ
(Cholesky, the free joints' block of M⁻¹) and u = Lᵀ x_f, |u|² = x_fᵀ W x_f and
A_f x_f = Ã u with Ãᵀ = L⁻¹ A_fᵀ. The identity path solves min |u|² s.t. Ã u ≤ b, and
x_f = L⁻ᵀ u. One row gives x_f = W⁻¹ a_fᵀ · b / (a_f W⁻¹ a_fᵀ); without locked joints
W⁻¹ = M, and with a = 2 dᵀ J M⁻¹ that is τ_qp = Jᵀ d · b / (2 dᵀ J M⁻¹ Jᵀ d): a force on
the body sphere along d, the change in acceleration M⁻¹ τ_qp of least kinetic-energy norm.
"""

from __future__ import annotations

import logging
import warnings
from ctypes import c_int
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import daqp
import numpy as np
import numpy.typing as npt
import qpsolvers
import scipy.sparse as sp
from scipy.linalg import solve_triangular

from ..exceptions import ScenarioError, SolverError
from .barriers import matvec
from .config import IDENTITY, INERTIA, QP_METRICS

logger = logging.getLogger(__name__)

Vector = npt.NDArray[np.float64]
Matrix = npt.NDArray[np.float64]

CLOSED_FORM = "closed-form"
AUTO = "auto"
DEFAULT_SOLVER = "clarabel"
#: The dense solver of the closed-form path when a step has more than one violated row (or a
#: closed-form step whose other rows would not hold): fast on these small dense QPs.
MULTI_ROW_SOLVER = "daqp"
#: A row a·x ≤ b counts as satisfied by a closed-form step within this slack [m²/s²].
ROW_SLACK = 1e-9

#: |a_f|² below this [(m²/(N·m·s²))²] makes a violated constraint unsatisfiable.
INFEASIBLE_NORM2 = 1e-20

#: Tight tolerances so that every backend agrees with the closed form to 1e-6 relative.
SOLVER_SETTINGS: dict[str, dict[str, Any]] = {
    # 1e-10 left 1 in 2700 real multi-row whole-arm QPs 3e-6 away from daqp; 1e-12: ≤ 7e-8
    "clarabel": {
        "tol_gap_abs": 1e-12,
        "tol_gap_rel": 1e-12,
        "tol_feas": 1e-12,
        "tol_ktratio": 1e-10,
    },
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True, "max_iter": 100000},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9},
}


class QpStatus(IntEnum):
    """Outcome of one filter call."""

    INACTIVE = 0  #: the nominal torque is safe; τ_qp = 0
    ACTIVE = 1  #: the filter changed the torque
    FAILED = 2  #: no solver could satisfy the constraints; τ_qp = 0 was applied and recorded


@dataclass(frozen=True)
class QP:
    """One control step's QP in the form handed to a solver.

    Attributes:
        H: Hessian, shape (n, n). c: linear cost, shape (n,).
        G: Inequality matrix, shape (m, n). h_qp: its bound, shape (m,).
        A_eq: Equality matrix, shape (p, n), or None. b_eq: shape (p,), or None.
    """

    H: Matrix
    c: Vector
    G: Matrix
    h_qp: Vector
    A_eq: Matrix | None
    b_eq: Vector | None


def locked_joints(nv: int, wrist_lock: bool) -> tuple[int, ...]:
    """Indices held at τ_qp = 0: the last three joints (the wrists) when ``wrist_lock``."""
    return tuple(range(max(nv - 3, 0), nv)) if wrist_lock else ()


def build_qp(
    a: Vector,
    b: float,
    locked: tuple[int, ...] = (),
    tau_nom: Vector | None = None,
    effort_limit: Vector | None = None,
    M_inv: Matrix | None = None,
) -> QP:
    """Assemble the QP of one step (dense, for inspection and tests).

    Args:
        a: ECBF row A = S J M⁻¹, shape (nv,).
        b: ECBF bound [m²/s²].
        locked: Joint indices with τ_qp = 0.
        tau_nom: Nominal torque [N·m], shape (nv,); needed with ``effort_limit``.
        effort_limit: |τ_nom − τ_qp| ≤ effort_limit [N·m], shape (nv,), or None.
        M_inv: M(q)⁻¹ [1/(kg·m²)], shape (nv, nv): the inertia metric, H = 2 M⁻¹; None: the
            identity metric, H = 2 I.
    """
    n = a.shape[0]
    G = a.reshape(1, n)
    h_qp = np.array([b])
    if effort_limit is not None:
        if tau_nom is None:
            raise ValueError("effort limits need the nominal torque")
        eye = np.eye(n)
        G = np.vstack([G, eye, -eye])
        h_qp = np.concatenate([h_qp, effort_limit + tau_nom, effort_limit - tau_nom])
    A_eq = b_eq = None
    if locked:
        A_eq = np.zeros((len(locked), n))
        A_eq[np.arange(len(locked)), list(locked)] = 1.0
        b_eq = np.zeros(len(locked))
    H = 2.0 * (np.eye(n) if M_inv is None else _symmetric(M_inv))
    return QP(H=H, c=np.zeros(n), G=G, h_qp=h_qp, A_eq=A_eq, b_eq=b_eq)


def _symmetric(M: Matrix) -> Matrix:
    """½ (M + Mᵀ): the solvers' Hessian exactly symmetric, shape (n, n)."""
    return np.asarray(0.5 * (M + M.T), dtype=float)


def build_qp_rows(
    A: Matrix,
    b: Vector,
    locked: tuple[int, ...] = (),
    tau_nom: Vector | None = None,
    effort_limit: Vector | None = None,
    M_inv: Matrix | None = None,
) -> QP:
    """Assemble the QP of one step with several ECBF rows A x ≤ b, shape (m, nv) and (m,)
    (dense, for the solvers and for tests); otherwise as :func:`build_qp`."""
    n = A.shape[1]
    one = build_qp(np.zeros(n), 0.0, locked, tau_nom, effort_limit, M_inv)
    G = np.vstack([A, one.G[1:]])
    h_qp = np.concatenate([np.asarray(b, dtype=float), one.h_qp[1:]])
    return QP(H=one.H, c=one.c, G=G, h_qp=h_qp, A_eq=one.A_eq, b_eq=one.b_eq)


def locked_indices(joint_names: list[str], locked: tuple[str, ...]) -> tuple[int, ...]:
    """Velocity indices of the joints named in ``locked``.

    Args:
        joint_names: Names of the robot's joints in velocity order (one velocity each).
        locked: Joint names to hold at τ_qp = 0.

    Raises:
        ScenarioError: A name is not a joint of the robot (the message lists them).
    """
    unknown = [name for name in locked if name not in joint_names]
    if unknown:
        raise ScenarioError(
            f"locked_joints: {', '.join(unknown)} not among the robot's joints "
            f"({', '.join(joint_names)})"
        )
    return tuple(sorted(joint_names.index(name) for name in locked))


def resolve_solver(name: str, *, effort_limits: bool) -> str:
    """Turn a solver name (``auto``, the closed form or a backend) into the path that will run.

    ``auto`` is the closed form when the QP has its shape (one inequality, equalities that
    only remove variables), and :data:`DEFAULT_SOLVER` otherwise (effort limits on).
    """
    if name == AUTO:
        return DEFAULT_SOLVER if effort_limits else CLOSED_FORM
    if name == CLOSED_FORM:
        if effort_limits:
            raise SolverError(
                "the closed form handles one inequality only; with torque_limits use a QP solver "
                f"({', '.join(qpsolvers.available_solvers)}) or {{solver}} auto",
                field="solver",
                value=name,
            )
        return name
    if name not in qpsolvers.available_solvers:
        raise SolverError(
            f"unknown or uninstalled QP solver {name!r}; available: "
            f"{', '.join([AUTO, CLOSED_FORM, *qpsolvers.available_solvers])}"
        )
    return name


class SafetyFilter:
    """Solves the ECBF QP of each control step with one fixed solver path.

    Matrices that do not change between steps (H of the identity metric, the lock, the
    sparse pattern of G) are built once; only G's values, the bounds and, with the inertia
    metric, H = 2 M⁻¹ are written per step.

    Args:
        nv: Number of joints.
        locked: Joint indices held at τ_qp = 0.
        solver: A name accepted by :func:`resolve_solver`.
        effort_limit: Enforce |τ| ≤ effort_limit [N·m], shape (nv,), or None.
        metric: ``"identity"`` (min |τ_qp|²) or ``"inertia"`` (min τ_qpᵀ M⁻¹ τ_qp; every
            solve then takes M⁻¹).
    """

    def __init__(
        self,
        nv: int,
        locked: tuple[int, ...],
        solver: str = AUTO,
        effort_limit: Vector | None = None,
        metric: str = IDENTITY,
    ) -> None:
        if metric not in QP_METRICS:
            raise ScenarioError(f"qp_metric must be one of {', '.join(QP_METRICS)}, got {metric!r}")
        self.nv = nv
        self.locked = locked
        self.free = np.array([i for i in range(nv) if i not in locked], dtype=int)
        self.effort_limit = effort_limit
        self.metric = metric
        self.solver = resolve_solver(solver, effort_limits=effort_limit is not None)
        self._zero = np.zeros(nv)
        if self.solver != CLOSED_FORM:
            self._setup_solver()
        elif metric == INERTIA:  # the identity path on the whitened torques u of the free joints
            self._whitened = SafetyFilter(len(self.free), (), CLOSED_FORM)

    def _setup_solver(self) -> None:
        n = self.nv
        m = 1 if self.effort_limit is None else 1 + 2 * n
        self._sparse = self.solver in qpsolvers.sparse_solvers
        G = np.zeros((m, n))
        G[0, :] = 1.0  # pattern of the ECBF row; values are written per step
        if self.effort_limit is not None:
            G[1 : 1 + n] = np.eye(n)
            G[1 + n :] = -np.eye(n)
        self._h = np.zeros(m)
        self._c = np.zeros(n)
        if self._sparse:
            self._H: Matrix | sp.csc_matrix = sp.csc_matrix(2.0 * np.eye(n))
            self._G: Matrix | sp.csc_matrix = sp.csc_matrix(G)
            # In CSC order, column j's first stored entry is row 0: the ECBF coefficient.
            self._row0 = self._G.indptr[:-1].copy()
        else:
            self._H = 2.0 * np.eye(n)
            self._G = G
        self._A_eq: Matrix | sp.csc_matrix | None = None
        self._b_eq: Vector | None = None
        if self.locked:
            A_eq = np.zeros((len(self.locked), n))
            A_eq[np.arange(len(self.locked)), list(self.locked)] = 1.0
            self._A_eq = sp.csc_matrix(A_eq) if self._sparse else A_eq
            self._b_eq = np.zeros(len(self.locked))

    def _metric_inverse(self, M_inv: Matrix | None) -> Matrix | None:
        """M⁻¹ for the inertia metric (required then), None for the identity metric."""
        if self.metric == IDENTITY:
            return None
        if M_inv is None:
            raise ValueError("the inertia metric needs M⁻¹ at every solve")
        return M_inv

    def solve(
        self, a: Vector, b: float, tau_nom: Vector, M_inv: Matrix | None = None
    ) -> tuple[Vector, QpStatus]:
        """τ_qp [N·m], shape (nv,), and the status of this step.

        Args:
            a: ECBF row, shape (nv,).
            b: ECBF bound.
            tau_nom: Nominal torque [N·m], shape (nv,) (used with effort limits).
            M_inv: M(q)⁻¹ [1/(kg·m²)], shape (nv, nv): needed by the inertia metric.
        """
        if self.solver == CLOSED_FORM:
            return self.solve_rows(a[None, :], np.array([b], dtype=float), tau_nom, M_inv)
        return self._solve_with_backend(a, b, tau_nom, self._metric_inverse(M_inv))

    def solve_rows(
        self, A: Matrix, b: Vector, tau_nom: Vector, M_inv: Matrix | None = None
    ) -> tuple[Vector, QpStatus]:
        """τ_qp for several ECBF rows A τ_qp ≤ b (one per body–obstacle pair) of one state:
        :meth:`solve_batch` of one.

        Args:
            A: Rows, shape (m, nv). b: Bounds, shape (m,). tau_nom: shape (nv,) [N·m].
            M_inv: M(q)⁻¹ [1/(kg·m²)], shape (nv, nv): needed by the inertia metric.
        """
        if self.solver == CLOSED_FORM:
            x, status = self.solve_batch(
                A[None], np.asarray(b, dtype=float)[None], tau_nom[None],
                None if M_inv is None else M_inv[None],
            )  # fmt: skip
            return x[0], QpStatus(int(status[0]))
        W = self._metric_inverse(M_inv)
        if len(b) == 1:
            return self._solve_with_backend(A[0], float(b[0]), tau_nom, W)
        return self._solve_dense(A, b, tau_nom, self.solver, W)

    def solve_batch(
        self, A: Matrix, b: Matrix, tau_nom: Matrix | None = None, M_inv: Matrix | None = None
    ) -> tuple[Matrix, npt.NDArray[np.int8]]:
        """τ_qp of a batch of states, and each one's :class:`QpStatus`.

        On the closed-form path, in numpy across the batch: if every b ≥ 0 (and no effort
        limits), τ_qp = 0 is the exact optimum and no solver runs. One violated row gives the
        exact x_f = a_f · b / |a_f|² (infeasible if |a_f|² ≤ :data:`INFEASIBLE_NORM2`), kept
        when it leaves every other row satisfied within :data:`ROW_SLACK`; any other state
        goes to :data:`MULTI_ROW_SOLVER`. Sums run in a fixed order, so a state's τ_qp has the
        same bits in a batch of any size. With the inertia metric, that path on the whitened
        rows (:meth:`_solve_batch_inertia`). With a named solver each state goes to it.

        Args:
            A: Rows, shape (m, rows, nv). b: Bounds, shape (m, rows).
            tau_nom: Nominal torques [N·m], shape (m, nv) (used with effort limits), or None.
            M_inv: M(q)⁻¹ of each state [1/(kg·m²)], shape (m, nv, nv): needed by the
                inertia metric.

        Returns:
            τ_qp, shape (m, nv); status, shape (m,).
        """
        m, rows, nv = A.shape
        x = np.zeros((m, nv))
        status = np.zeros(m, dtype=np.int8)
        tau = tau_nom if tau_nom is not None else np.zeros((m, nv))
        if self.solver != CLOSED_FORM:
            for i in range(m):
                W = None if M_inv is None else M_inv[i]
                x[i], status[i] = self.solve_rows(A[i], b[i], tau[i], W)
            return x, status
        if self.metric == INERTIA:
            W_all = self._metric_inverse(M_inv)
            assert W_all is not None
            return self._solve_batch_inertia(A, b, W_all)
        violated = ~(b >= 0.0)
        count = violated.sum(axis=1)
        dense = count > 1
        one = np.flatnonzero(count == 1)
        if len(one):
            row = violated[one].argmax(axis=1)
            af = A[one, row][:, self.free]
            bound = b[one, row]
            norm2 = np.zeros(len(one))
            for j in range(af.shape[1]):
                norm2 = norm2 + af[:, j] * af[:, j]
            ok = ~(norm2 <= INFEASIBLE_NORM2)
            solved = one[ok]
            x[solved[:, None], self.free] = af[ok] * (bound[ok] / norm2[ok])[:, None]
            status[solved] = QpStatus.ACTIVE
            status[one[~ok]] = QpStatus.FAILED
            if rows > 1:  # the other rows must hold, else the QP decides
                holds = np.zeros(len(one), dtype=bool)
                holds[ok] = (matvec(A[solved], x[solved]) <= b[solved] + ROW_SLACK).all(axis=1)
                dense[one[~holds]] = True
        for i in np.flatnonzero(dense).tolist():
            x[i], status[i] = self._solve_dense(A[i], b[i], tau[i], MULTI_ROW_SOLVER)
        return x, status

    def _solve_batch_inertia(
        self, A: Matrix, b: Matrix, M_inv: Matrix
    ) -> tuple[Matrix, npt.NDArray[np.int8]]:
        """The closed-form path with the inertia metric: for each state with some b < 0,
        W = (M⁻¹)_ff = L Lᵀ, the whitened rows Ãᵀ = L⁻¹ A_fᵀ, the identity path on
        min |u|² s.t. Ã u ≤ b (:attr:`_whitened`), and x_f = L⁻ᵀ u; FAILED (x = 0) when W is
        not positive definite. States with every b ≥ 0 get x = 0 without a factorisation.

        Args:
            A: Rows, shape (m, rows, nv). b: Bounds, shape (m, rows).
            M_inv: M(q)⁻¹ of each state [1/(kg·m²)], shape (m, nv, nv).

        Returns:
            τ_qp, shape (m, nv); status, shape (m,).
        """
        m, _, nv = A.shape
        x = np.zeros((m, nv))
        status = np.zeros(m, dtype=np.int8)
        f = self.free
        for i in np.flatnonzero(~(b >= 0.0).all(axis=1)).tolist():
            try:
                L = np.linalg.cholesky(_symmetric(M_inv[i][np.ix_(f, f)]))
            except np.linalg.LinAlgError:
                status[i] = QpStatus.FAILED
                continue
            rows = solve_triangular(L, A[i][:, f].T, lower=True).T
            u, st = self._whitened.solve_batch(rows[None], b[i][None])
            status[i] = st[0]
            if st[0] == QpStatus.ACTIVE:
                x[i, f] = solve_triangular(L.T, u[0], lower=False)
        return x, status

    def _solve_dense(
        self, A: Matrix, b: Vector, tau_nom: Vector, solver: str, M_inv: Matrix | None = None
    ) -> tuple[Vector, QpStatus]:
        if solver == "daqp" and self.effort_limit is None:
            x = self._solve_daqp(A, b, M_inv)
        else:
            x = self._solve_qpsolvers(A, b, tau_nom, solver, M_inv)
        if x is None:
            return self._zero, QpStatus.FAILED
        active = bool(np.any(b < 0.0)) or bool(np.any(np.abs(x) > 1e-9))
        return np.asarray(x, dtype=float), QpStatus.ACTIVE if active else QpStatus.INACTIVE

    def _solve_qpsolvers(
        self, A: Matrix, b: Vector, tau_nom: Vector, solver: str, M_inv: Matrix | None
    ) -> Vector | None:
        qp = build_qp_rows(A, b, self.locked, tau_nom, self.effort_limit, M_inv)
        if solver in qpsolvers.sparse_solvers and solver not in qpsolvers.dense_solvers:
            G: Matrix | sp.csc_matrix = sp.csc_matrix(qp.G)
            H: Matrix | sp.csc_matrix = sp.csc_matrix(qp.H)
            A_eq: Matrix | sp.csc_matrix | None = (
                sp.csc_matrix(qp.A_eq) if qp.A_eq is not None else None
            )
        else:
            G, H, A_eq = qp.G, qp.H, qp.A_eq
        return _run_solver(qpsolvers.Problem(H, qp.c, G, qp.h_qp, A_eq, qp.b_eq), solver)

    def _solve_daqp(self, A: Matrix, b: Vector, M_inv: Matrix | None = None) -> Vector | None:
        """daqp's solution of the rows A x ≤ b and the lock, called directly: the arrays
        qpsolvers' daqp interface passes for this QP (H = 2 I, or 2 M⁻¹ with the inertia
        metric; inequalities, then the lock's equalities with sense 5; lower bounds −1e30),
        so the same bits in about a quarter of the time (``tests/test_cbf.py``); None when
        daqp fails or raises."""
        n, rows, locked = self.nv, len(b), self.locked
        total = rows + len(locked)
        constraints = np.zeros((total, n))
        constraints[:rows] = A
        constraints[rows + np.arange(len(locked)), list(locked)] = 1.0
        upper = np.zeros(total)
        upper[:rows] = b
        sense = np.zeros(total, dtype=c_int)
        sense[rows:] = 5
        H = 2.0 * (np.eye(n) if M_inv is None else _symmetric(M_inv))
        try:
            x, _, exitflag, _ = daqp.solve(
                H, np.zeros(n), constraints, upper, np.full(total, -1e30), sense
            )
        except Exception as exc:
            logger.debug("daqp raised %s", exc)
            return None
        if exitflag <= 0 or x is None or not np.all(np.isfinite(x)):
            return None
        return np.asarray(x, dtype=float)

    def _solve_with_backend(
        self, a: Vector, b: float, tau_nom: Vector, M_inv: Matrix | None = None
    ) -> tuple[Vector, QpStatus]:
        n = self.nv
        if isinstance(self._G, sp.csc_matrix):
            self._G.data[self._row0] = a
        else:
            self._G[0, :] = a
        self._h[0] = b
        if self.effort_limit is not None:
            self._h[1 : 1 + n] = self.effort_limit + tau_nom
            self._h[1 + n :] = self.effort_limit - tau_nom
        H = self._H
        if M_inv is not None:
            H = 2.0 * _symmetric(M_inv)
            H = sp.csc_matrix(H) if self._sparse else H
        problem = qpsolvers.Problem(H, self._c, self._G, self._h, self._A_eq, self._b_eq)
        x = _run_solver(problem, self.solver)
        if x is None:
            return self._zero, QpStatus.FAILED
        active = b < 0.0 or (self.effort_limit is not None and bool(np.any(np.abs(x) > 1e-9)))
        return np.asarray(x, dtype=float), QpStatus.ACTIVE if active else QpStatus.INACTIVE


def _run_solver(problem: qpsolvers.Problem, solver: str) -> Vector | None:
    """qpsolvers' solution of ``problem`` with ``solver`` (its :data:`SOLVER_SETTINGS`), or
    None when the solver raises, finds nothing or returns non-finite numbers: a failed step
    is data inside a run."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            solution = qpsolvers.solve_problem(
                problem, solver=solver, **SOLVER_SETTINGS.get(solver, {})
            )
        except Exception as exc:
            logger.debug("solver %s raised %s", solver, exc)
            return None
    x = solution.x
    if not solution.found or x is None or not np.all(np.isfinite(x)):
        return None
    return np.asarray(x, dtype=float)
