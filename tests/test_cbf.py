"""The safety filter: the closed form against real QP solvers, and its edge cases."""

from __future__ import annotations

import numpy as np
import pytest

from cbfsweep.core.cbf import (
    CLOSED_FORM,
    QpStatus,
    SafetyFilter,
    build_qp,
    locked_joints,
    resolve_solver,
)
from cbfsweep.core.config import RunSpec
from cbfsweep.core.simulate import Simulator
from cbfsweep.exceptions import SolverError

LOCK = locked_joints(6, True)


@pytest.fixture(scope="module")
def real_qps(simulator: Simulator) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """(A, b, τ_nom) at thousands of states visited by real runs, with their own gains."""
    qps = []
    for r_o, k1, k2 in [(0.2, 10, 10), (0.2, 10, 20), (0.4, 5, 30), (0.1, 1, 1)]:
        spec = RunSpec(r_o, k1, k2)
        cols = simulator.run(spec).trajectory_columns()
        for i in range(0, len(cols["t"]), 1):
            q = np.array([cols[f"q_{j}"][i] for j in range(6)])
            v = np.array([cols[f"v_{j}"][i] for j in range(6)])
            tau_nom, A, b, _ = simulator.control_terms(cols["t"][i], q, v, spec)
            qps.append((A, b, tau_nom))
    return qps


def test_real_states_exercise_both_branches(real_qps):
    bs = np.array([b for _, b, _ in real_qps])
    assert len(bs) >= 4000
    assert (bs < 0).sum() > 500
    assert (bs >= 0).sum() > 500


@pytest.mark.parametrize("solver", ["clarabel", "daqp", "quadprog"])
def test_closed_form_equals_qp_solvers_on_real_states(real_qps, solver: str):
    closed = SafetyFilter(6, LOCK, CLOSED_FORM)
    backend = SafetyFilter(6, LOCK, solver)
    worst = 0.0
    for A, b, tau_nom in real_qps:
        x_cf, status_cf = closed.solve(A, b, tau_nom)
        x_qp, status_qp = backend.solve(A, b, tau_nom)
        assert status_cf != QpStatus.FAILED and status_qp != QpStatus.FAILED
        err = np.linalg.norm(x_cf - x_qp) / max(np.linalg.norm(x_cf), 1.0)
        worst = max(worst, err)
    assert worst <= 1e-6, f"{solver}: worst relative difference {worst:.2e}"


def test_closed_form_is_optimal_and_feasible(real_qps):
    """KKT: the solution satisfies A x ≤ b, keeps the wrists at 0, and is parallel to A_free."""
    closed = SafetyFilter(6, LOCK, CLOSED_FORM)
    for A, b, tau_nom in real_qps:
        x, status = closed.solve(A, b, tau_nom)
        assert A @ x <= b + 1e-9 * max(1.0, abs(b))
        assert np.all(x[3:] == 0.0)
        if b < 0:
            assert status == QpStatus.ACTIVE
            assert np.isclose(A @ x, b, rtol=1e-12)
            cos = (A[:3] @ x[:3]) / (np.linalg.norm(A[:3]) * np.linalg.norm(x[:3]))
            assert cos == pytest.approx(-1.0, abs=1e-12)  # b < 0: x points against A


@pytest.mark.parametrize("solver", [CLOSED_FORM, "clarabel", "daqp"])
def test_safe_nominal_torque_passes_unchanged(solver: str):
    f = SafetyFilter(6, LOCK, solver)
    A = np.array([0.3, -0.2, 0.1, 0.5, 0.5, 0.5])
    x, status = f.solve(A, 2.5, np.zeros(6))
    assert status == QpStatus.INACTIVE
    assert np.allclose(x, 0.0, atol=1e-9)


@pytest.mark.parametrize("solver", [CLOSED_FORM, "clarabel", "daqp"])
def test_unsatisfiable_qp_is_reported_not_hidden(solver: str):
    """With the wrists locked and A zero on the free joints, A x ≤ b < 0 has no solution."""
    f = SafetyFilter(6, LOCK, solver)
    x, status = f.solve(np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0]), -1.0, np.zeros(6))
    assert status == QpStatus.FAILED
    assert np.all(x == 0.0)


def test_unlocked_wrists_use_all_joints():
    f = SafetyFilter(6, locked_joints(6, False), CLOSED_FORM)
    A = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    x, status = f.solve(A, -3.0, np.zeros(6))
    assert status == QpStatus.ACTIVE
    assert np.allclose(x, [0, 0, 0, -1, -1, -1])


def test_effort_limits_are_respected_by_the_solver():
    limit = np.full(6, 10.0)
    f = SafetyFilter(6, (), "clarabel", effort_limit=limit)
    tau_nom = np.array([5.0, -5.0, 9.0, 0.0, 0.0, 0.0])
    A = np.ones(6)
    x, status = f.solve(A, -30.0, tau_nom)
    assert status == QpStatus.ACTIVE
    assert np.all(np.abs(tau_nom - x) <= limit + 1e-6)
    assert A @ x <= -30.0 + 1e-6


def test_build_qp_shapes_and_lock():
    qp = build_qp(np.arange(6.0), -1.0, LOCK, np.zeros(6), np.ones(6))
    assert qp.G.shape == (13, 6) and qp.h_qp.shape == (13,)
    assert qp.A_eq is not None and qp.A_eq.shape == (3, 6)
    assert np.allclose(qp.A_eq[:, 3:], np.eye(3))


def test_auto_picks_closed_form_unless_effort_limits():
    assert resolve_solver("auto", effort_limits=False) == CLOSED_FORM
    assert resolve_solver("auto", effort_limits=True) == "clarabel"
    with pytest.raises(SolverError, match="available"):
        resolve_solver("cplex-typo", effort_limits=False)
    with pytest.raises(SolverError, match="one inequality"):
        resolve_solver(CLOSED_FORM, effort_limits=True)


def _batch_states(seed: int, m: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(m, rows, 6))
    b = rng.normal(size=(m, rows))
    b[: m // 4] = np.abs(b[: m // 4])  # some states with every row satisfied
    return A, b


@pytest.mark.parametrize("rows", [1, 3])
def test_a_batch_gives_each_state_the_bits_it_has_alone(rows: int):
    """solve_batch over many states equals solve_rows state by state, bit for bit, in any
    order of the batch; every τ_qp it returns satisfies its rows (or the QP said FAILED)."""
    f = SafetyFilter(6, LOCK, CLOSED_FORM)
    A, b = _batch_states(rows, 64, rows)
    x, status = f.solve_batch(A, b)
    perm = np.random.default_rng(7).permutation(len(b))
    x_perm, status_perm = f.solve_batch(A[perm], b[perm])
    assert np.array_equal(x_perm, x[perm]) and np.array_equal(status_perm, status[perm])
    for i in range(len(b)):
        x_i, status_i = f.solve_rows(A[i], b[i], np.zeros(6))
        assert np.array_equal(x_i, x[i]) and status_i == status[i]
        if status[i] == QpStatus.INACTIVE:
            assert (b[i] >= 0).all() and not x[i].any()
        elif status[i] == QpStatus.ACTIVE:
            assert (A[i] @ x[i] <= b[i] + 1e-6).all()
            assert np.abs(x[i][list(LOCK)]).max() <= 1e-9  # daqp holds the lock to rounding
    assert {int(s) for s in status} >= {QpStatus.INACTIVE, QpStatus.ACTIVE}


def test_batched_rows_equal_the_textbook_product():
    """constraint_rows = 2 dᵀ J M⁻¹ and matvec = M x, to rounding, over a batch."""
    from cbfsweep.core.barriers import constraint_rows, matvec

    rng = np.random.default_rng(3)
    d, J = rng.normal(size=(5, 4, 3)), rng.normal(size=(5, 4, 3, 6))
    M_inv = rng.normal(size=(5, 6, 6))
    A = constraint_rows(d, J, M_inv)
    expected = np.einsum("mpc,mpcn,mnk->mpk", 2 * d, J, M_inv)
    assert np.allclose(A, expected, rtol=1e-13, atol=1e-13)
    x = rng.normal(size=(5, 6))
    assert np.allclose(matvec(M_inv, x), np.einsum("mij,mj->mi", M_inv, x), rtol=1e-13)


@pytest.mark.parametrize("lock", [LOCK, ()])
def test_daqp_called_directly_gives_the_bits_of_qpsolvers(
    lock: tuple[int, ...], monkeypatch: pytest.MonkeyPatch
):
    """The multi-row path calls daqp without qpsolvers (here qpsolvers refuses to be called
    from the filter): the same x, bit for bit, as ``qpsolvers.solve_problem(..., "daqp")`` on
    the QP of ``build_qp_rows``, with and without the wrist lock; an unsatisfiable QP fails
    on both."""
    import qpsolvers

    from cbfsweep.core import cbf
    from cbfsweep.core.cbf import build_qp_rows

    f = SafetyFilter(6, lock, CLOSED_FORM)
    A, b = _batch_states(5, 300, 4)
    b[:, 0] = -np.abs(b[:, 0]) - 1e-3  # at least one violated row
    solved = 0
    for i in range(len(b)):
        qp = build_qp_rows(A[i], b[i], lock)
        problem = qpsolvers.Problem(qp.H, qp.c, qp.G, qp.h_qp, qp.A_eq, qp.b_eq)
        expected = qpsolvers.solve_problem(problem, solver="daqp")
        with monkeypatch.context() as patch:
            patch.setattr(cbf, "_run_solver", None)  # not called: daqp directly
            x, status = f._solve_dense(A[i], b[i], np.zeros(6), "daqp")
        if not expected.found:
            assert status == QpStatus.FAILED and not x.any()
            continue
        assert status == QpStatus.ACTIVE and np.array_equal(x, expected.x)
        assert (A[i] @ x <= b[i] + 1e-6).all()
        solved += int((b[i] < 0).sum() > 1)
    assert solved > 50  # many-row QPs solved, not only failures
    # a <= -1 and a >= +1 on the same free joint: no x
    A_bad = np.zeros((2, 6))
    A_bad[0, 0], A_bad[1, 0] = 1.0, -1.0
    x, status = f._solve_dense(A_bad, np.array([-1.0, -1.0]), np.zeros(6), "daqp")
    assert status == QpStatus.FAILED and not x.any()
