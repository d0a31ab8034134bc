"""The compiled safety filter (cbfsweep.core.kernel.barriers, .filter) against the Python path.

The rows: :func:`~cbfsweep.core.kernel.barriers.barrier_rows` runs the same operations in the
same order as ``barriers.pair_terms``, ``constraint_rows`` and ``ecbf_bounds``, so on the same
inputs it gives the same bits; from the kernel's own kinematics against Pinocchio's it holds
1e-12 relative. The QP: one violated row is the closed form, bit for bit against
``SafetyFilter``; several rows go to the kernel's Goldfarb–Idnani active-set method where the
Python path calls daqp: its KKT residuals are held to 1e-12 (relative to the problem's scale)
and its x to daqp's and quadprog's to 1e-9 relative (what daqp itself promises; measured on
the real whole-arm QPs below: 4e-12). Statuses are the Python path's.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from cbfsweep.core import barriers, cbf
from cbfsweep.core.body_frames import body_frames
from cbfsweep.core.cbf import QpStatus, SafetyFilter
from cbfsweep.core.config import ObstacleSpec, RunSpec, Scenario
from cbfsweep.core.kernel import barriers as kb
from cbfsweep.core.kernel import chain_model, frame_set, workspace
from cbfsweep.core.kernel import filter as kf
from cbfsweep.core.kernel.dynamics import cholesky_inverse
from cbfsweep.core.kernel.terms import state_terms
from cbfsweep.core.robot import Robot
from cbfsweep.core.simulate import Simulator

#: The first run on a machine compiles the kernel (tens of seconds); later runs load numba's cache.
pytestmark = pytest.mark.slow

#: KKT residuals, relative to the problem's scale (see ``kkt_residual``).
KKT_RTOL = 1e-12
#: The kernel's x against daqp's and quadprog's, relative to the largest entry.
SOLVER_RTOL = 1e-9

Solution = tuple[np.ndarray, int, np.ndarray]


def unlocked_mask(nv: int, locked: tuple[int, ...]) -> np.ndarray:
    mask = np.ones(nv, dtype=bool)
    mask[list(locked)] = False
    return mask


def kernel_solve(A: np.ndarray, b: np.ndarray, locked: tuple[int, ...]) -> Solution:
    """(x, status, λ) of the kernel's filter."""
    m, nv = A.shape
    work = kf.filter_work(nv, m)
    x = np.full(nv, np.nan)
    status = kf.solve_filter(A, b, unlocked_mask(nv, locked), x, work)
    return x, status, work.lam[:m].copy()


def kkt_residual(A: np.ndarray, b: np.ndarray, locked: tuple[int, ...], sol: Solution) -> float:
    """The largest KKT residual of (x, λ), each relative to its scale: primal feasibility
    a·x − b and complementarity λ (b − a·x) against |b| + |A_f||x|; stationarity
    x_f + A_fᵀλ against |x| + |A_f||λ|; λ ≥ 0 against |λ|. Locked x must be exactly 0."""
    x, _, lam = sol
    free = unlocked_mask(A.shape[1], locked)
    assert np.all(x[~free] == 0.0)
    Af = A[:, free]
    a_max, x_max, lam_max = np.abs(Af).max(initial=0.0), np.abs(x).max(), np.abs(lam).max()
    scale = max(np.abs(b).max() + a_max * x_max, 1e-300)
    slack = b - A @ x
    primal = max(0.0, -slack.min()) / scale
    complementarity = np.abs(lam * slack).max() / max(scale * lam_max, 1e-300)
    dual = max(0.0, -lam.min()) / max(lam_max, 1e-300)
    residual = x[free] + Af.T @ lam
    stationarity = np.abs(residual).max(initial=0.0) / max(x_max + a_max * lam_max, 1e-300)
    return float(max(primal, complementarity, dual, stationarity))


def relative(x: np.ndarray, reference: np.ndarray) -> float:
    return float(np.abs(x - reference).max() / max(np.abs(reference).max(), 1e-300))


def test_statuses_and_thresholds_are_the_python_paths() -> None:
    assert (kf.INACTIVE, kf.ACTIVE, kf.FAILED) == (
        QpStatus.INACTIVE,
        QpStatus.ACTIVE,
        QpStatus.FAILED,
    )
    assert kf.ROW_SLACK == cbf.ROW_SLACK and kf.INFEASIBLE_NORM2 == cbf.INFEASIBLE_NORM2


def random_qp(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """A random QP of 1–20 rows on 6 or 9 joints with a random lock, with the degenerate
    rows real ones have and worse: exact duplicates, positive multiples, opposite rows,
    rows zero on the free joints, rows of very different lengths."""
    nv = int(rng.choice([6, 9]))
    m = int(rng.integers(1, 21))
    locked = tuple(int(j) for j in np.flatnonzero(rng.random(nv) < 0.3))
    A = rng.normal(size=(m, nv)) * 10.0 ** rng.uniform(-2, 2, size=(m, 1))
    b = (rng.normal(size=m) + 1.0) * 10.0 ** rng.uniform(-2, 2, size=m)
    for i in range(1, m):
        kind = rng.random()
        k = int(rng.integers(0, i))
        if kind < 0.1:
            A[i], b[i] = A[k], b[k] + abs(rng.normal())
        elif kind < 0.2:
            scale = 10.0 ** rng.uniform(-1, 1)
            A[i], b[i] = scale * A[k], scale * b[k]
        elif kind < 0.25:
            A[i] = -A[k]
        elif kind < 0.3:
            A[i, unlocked_mask(nv, locked)] = 0.0
    return A, b, locked


def test_random_qps_meet_kkt_and_agree_with_daqp_and_quadprog() -> None:
    rng = np.random.default_rng(20231213)
    counts = dict.fromkeys(QpStatus, 0)
    worst_kkt = worst_daqp = worst_quadprog = 0.0
    for _ in range(1500):
        A, b, locked = random_qp(rng)
        nv = A.shape[1]
        sol = kernel_solve(A, b, locked)
        x, status, _ = sol
        counts[QpStatus(status)] += 1
        daqp_x, daqp_status = SafetyFilter(nv, locked, "daqp").solve_rows(A, b, np.zeros(nv))
        assert status == daqp_status, (A, b, locked)
        if status == QpStatus.FAILED:
            assert np.all(x == 0.0)
            continue
        worst_kkt = max(worst_kkt, kkt_residual(A, b, locked, sol))
        if status == QpStatus.ACTIVE:
            worst_daqp = max(worst_daqp, relative(x, daqp_x))
            quadprog_x, _ = SafetyFilter(nv, locked, "quadprog").solve_rows(A, b, np.zeros(nv))
            worst_quadprog = max(worst_quadprog, relative(x, quadprog_x))
    assert min(counts.values()) > 100, counts
    assert worst_kkt <= KKT_RTOL
    assert worst_daqp <= SOLVER_RTOL and worst_quadprog <= SOLVER_RTOL


@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 6).flatmap(
        lambda nv: st.tuples(
            arrays(
                np.float64,
                st.tuples(st.integers(1, 12), st.just(nv)),
                elements=st.integers(-4, 4).map(float),
            ),
            st.integers(0, 2**32 - 1),
        )
    )
)
def test_small_qps_with_integer_entries_meet_kkt(case: tuple[np.ndarray, int]) -> None:
    """Integer rows make exact duplicates, opposite rows, zero rows and ties common."""
    A, seed = case
    rng = np.random.default_rng(seed)
    m, nv = A.shape
    b = rng.integers(-4, 5, size=m).astype(float)
    locked = tuple(int(j) for j in np.flatnonzero(rng.random(nv) < 0.3))[: nv - 1]
    sol = kernel_solve(A, b, locked)
    _, status_daqp = SafetyFilter(nv, locked, "daqp").solve_rows(A, b, np.zeros(nv))
    assert sol[1] == status_daqp
    if sol[1] != QpStatus.FAILED:
        assert kkt_residual(A, b, locked, sol) <= KKT_RTOL


def test_one_violated_row_is_the_closed_form_bit_for_bit() -> None:
    """One row, or one violated row whose step keeps the others: the bits of solve_batch."""
    rng = np.random.default_rng(5)
    closed = 0
    for _ in range(500):
        nv = int(rng.choice([6, 9]))
        locked = tuple(int(j) for j in np.flatnonzero(rng.random(nv) < 0.4))
        m = int(rng.integers(1, 5))
        A = rng.normal(size=(m, nv))
        b = np.abs(rng.normal(size=m)) * 50.0
        b[int(rng.integers(0, m))] = -abs(rng.normal())
        x, status, lam = kernel_solve(A, b, locked)
        reference, ref_status = SafetyFilter(nv, locked, "closed-form").solve_rows(
            A, b, np.zeros(nv)
        )
        assert status == ref_status
        if np.count_nonzero(lam) == 1 and status == QpStatus.ACTIVE:
            closed += 1
            np.testing.assert_array_equal(x, reference)
            row = int(np.flatnonzero(lam)[0])
            if m == 1:
                one, _ = SafetyFilter(nv, locked, "closed-form").solve(A[0], b[0], np.zeros(nv))
                np.testing.assert_array_equal(x, one)
            assert kkt_residual(A, b, locked, (x, status, lam)) <= KKT_RTOL
            norm2 = 0.0
            for a in A[row, unlocked_mask(nv, locked)]:
                norm2 = norm2 + a * a
            assert lam[row] == -(b[row] / norm2)
    assert closed > 300


def test_safe_rows_leave_the_torque_alone() -> None:
    A = np.random.default_rng(1).normal(size=(4, 6))
    x, status, lam = kernel_solve(A, np.array([0.0, 1.0, 2.0, 0.5]), (3, 4, 5))
    assert status == QpStatus.INACTIVE and np.all(x == 0.0) and np.all(lam == 0.0)


@pytest.mark.parametrize(
    ("A", "b"),
    [
        # the only row is zero on the free joints
        (np.array([[0.0, 0.0, 0.0, 1.0, 2.0, 3.0]]), np.array([-1.0])),
        # the same with other rows
        (np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0], [1.0, 0, 0, 0, 0, 0]]), np.array([-1.0, 1.0])),
        # x0 ≤ −1 and x0 ≥ 1
        (np.array([[1.0, 0, 0, 0, 0, 0], [-1.0, 0, 0, 0, 0, 0]]), np.array([-1.0, -1.0])),
        # x0 + x1 ≤ −1, x0 ≥ 0, x1 ≥ 0 (no pair of rows is contradictory)
        (
            np.array([[1.0, 1.0, 0, 0, 0, 0], [-1.0, 0, 0, 0, 0, 0], [0, -1.0, 0, 0, 0, 0]]),
            np.array([-1.0, 0.0, 0.0]),
        ),
    ],
)
def test_unsatisfiable_rows_fail_with_zero_torque(A: np.ndarray, b: np.ndarray) -> None:
    locked = (3, 4, 5)
    x, status, lam = kernel_solve(A, b, locked)
    assert status == QpStatus.FAILED and np.all(x == 0.0) and np.all(lam == 0.0)
    _, python_status = SafetyFilter(6, locked, "closed-form").solve_rows(A, b, np.zeros(6))
    assert python_status == QpStatus.FAILED


def test_a_nan_row_among_several_fails() -> None:
    """A NaN bound (a diverged state) with other rows: FAILED and x = 0, where daqp skips the
    row and returns the optimum of the others (the one status that differs, on purpose)."""
    A = np.array([[1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0]])
    for b in (np.array([-1.0, np.nan]), np.array([np.nan, -1.0])):
        x, status, _ = kernel_solve(A, b, (3, 4, 5))
        assert status == QpStatus.FAILED and np.all(x == 0.0)
    A[1, 0] = np.nan
    x, status, _ = kernel_solve(A, np.array([-1.0, -1.0]), (3, 4, 5))
    assert status == QpStatus.FAILED and np.all(x == 0.0)


def test_rank_deficient_rows_are_solved_or_proved_infeasible() -> None:
    """Up to 30 rows spanning 3 directions on 7 free joints: an optimum meets KKT to 1e-12,
    and every FAILED QP is infeasible by HiGHS' LP (daqp itself reports some of the feasible
    ones of this kind as failed, so it is no reference here)."""
    from scipy.optimize import linprog

    rng = np.random.default_rng(7)
    locked = (7, 8)
    free = unlocked_mask(9, locked)
    counts = dict.fromkeys(QpStatus, 0)
    for _ in range(300):
        m = int(rng.integers(2, 31))
        A = rng.normal(size=(m, 3)) @ rng.normal(size=(3, 9))
        b = rng.normal(size=m)
        sol = kernel_solve(A, b, locked)
        counts[QpStatus(sol[1])] += 1
        lp = linprog(np.zeros(7), A_ub=A[:, free], b_ub=b, bounds=[(None, None)] * 7)
        if sol[1] == QpStatus.FAILED:
            assert lp.status == 2  # infeasible
        else:
            assert lp.status == 0 and kkt_residual(A, b, locked, sol) <= KKT_RTOL
    assert counts[QpStatus.ACTIVE] > 50 and counts[QpStatus.FAILED] > 50


def test_duplicate_rows_give_the_optimum_of_the_tighter_one() -> None:
    a = np.array([1.0, 2.0, -1.0, 0.5, 0.0, 0.0])
    A = np.array([a, a, 3.0 * a, -a + 1e-3])
    b = np.array([-1.0, -2.0, -3.0, 5.0])
    sol = kernel_solve(A, b, ())
    x, status, _ = sol
    assert status == QpStatus.ACTIVE
    np.testing.assert_allclose(x, a * (-2.0 / (a @ a)), rtol=1e-14)
    assert kkt_residual(A, b, (), sol) <= KKT_RTOL


OBSTACLES = (
    ObstacleSpec(phase=0.5),
    ObstacleSpec(radius=0.1, phase=0.3, offset=(0.0, 0.3, 0.0), velocity=(0.0, -0.1, 0.0)),
    ObstacleSpec(radius=0.1, centre=(0.6, 0.6, 0.4)),
)


def recorded_qps(
    monkeypatch: pytest.MonkeyPatch, scenario: Scenario, spec: RunSpec
) -> list[tuple[np.ndarray, np.ndarray, tuple[int, ...], np.ndarray, int]]:
    """(A, b, locked, τ_qp, status) of every QP the simulator's filter solved in one run."""
    qps = []
    solve = SafetyFilter.solve_batch

    def record(
        self: SafetyFilter,
        A: np.ndarray,
        b: np.ndarray,
        tau: np.ndarray | None = None,
        M_inv: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        x, status = solve(self, A, b, tau, M_inv)
        for i in range(len(b)):
            qps.append((A[i].copy(), b[i].copy(), self.locked, x[i].copy(), int(status[i])))
        return x, status

    monkeypatch.setattr(SafetyFilter, "solve_batch", record)
    Simulator(scenario, engine="reference").run(spec)
    monkeypatch.setattr(SafetyFilter, "solve_batch", solve)
    return qps


def test_real_whole_arm_qps_equal_the_python_filter(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every QP of a whole-arm run (26 spheres, three obstacles, one moving; 78 rows) whose
    filter woke: the same status, x within 1e-9 of the Python path's (closed form or daqp;
    measured 3.9e-12), KKT within 1e-12."""
    scenario = Scenario(bodies="arm", t_move=4.0, t_end=4.0, obstacles=OBSTACLES)
    qps = recorded_qps(monkeypatch, scenario, RunSpec(0.3, 10.0, 10.0))
    multi = sum(1 for _, b, *_ in qps if np.count_nonzero(b < 0) > 1)
    assert len(qps) > 2000 and multi > 2000
    worst, failed = 0.0, 0
    for A, b, locked, reference, status in qps:
        sol = kernel_solve(A, b, locked)
        assert sol[1] == status
        if status == QpStatus.FAILED:
            failed += 1
            continue
        worst = max(worst, relative(sol[0], reference))
        assert kkt_residual(A, b, locked, sol) <= KKT_RTOL
    assert worst <= SOLVER_RTOL
    assert 0 < failed < len(qps) // 10


def test_real_paper_qps_are_the_closed_form_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """The paper's single end-effector row with the wrists locked, on a shortened run."""
    qps = recorded_qps(monkeypatch, Scenario(t_move=4.0, t_end=4.0), RunSpec(0.2, 10.0, 10.0))
    assert len(qps) > 200
    for A, b, locked, reference, status in qps:
        x, kernel_status, _ = kernel_solve(A, b, locked)
        assert kernel_status == status
        np.testing.assert_array_equal(x, reference)


@pytest.fixture(scope="module")
def whole_arm() -> tuple[Robot, Simulator]:
    scenario = Scenario(bodies="arm", obstacles=OBSTACLES)
    robot = Robot(scenario)
    return robot, Simulator(scenario, robot=robot, engine="reference")


def test_barrier_rows_are_the_python_rows(whole_arm: tuple[Robot, Simulator]) -> None:
    """On random states of the whole UR10 (26 spheres, three obstacles, one moving), from the
    kernel's kinematics: the kernel's rows have the bits of barriers.pair_terms,
    ecbf_bounds and constraint_rows on the same inputs; the obstacles' centres those of
    MovingSphere.centres."""
    robot, sim = whole_arm
    model = robot.model
    frames = frame_set(model, [b.frame_id for b in body_frames(robot, sim.scenario)])
    chain = chain_model(model)
    ws = workspace(chain, frames)
    obstacles = sim.obstacles(0.25)
    start = np.array([o.centre for o in obstacles])
    velocities = np.array([o.velocity for o in obstacles])
    t0 = np.array([o.t0 for o in obstacles])
    n_bodies, nv = frames.joint.shape[0], model.nv
    r_m2 = sim.plant.pair_radii(obstacles)[0]
    work = kb.row_work(nv, len(r_m2))
    centres, p_dot, p_acc = np.zeros((3, 3)), np.zeros((n_bodies, 3)), np.zeros((n_bodies, 3))
    M_inv = np.zeros((nv, nv))
    rng = np.random.default_rng(11)
    for _ in range(50):
        q, v, a_ref = rng.uniform(-3, 3, nv), rng.uniform(-2, 2, nv), rng.uniform(-9, 9, nv)
        t, k1, k2 = (
            float(rng.uniform(0, 12)),
            float(rng.uniform(1, 100)),
            float(rng.uniform(1, 100)),
        )
        assert state_terms(chain, frames, q, v, ws)
        cholesky_inverse(ws.L, M_inv)
        kb.body_motions(ws.J, ws.drift, v, a_ref, p_dot, p_acc)
        kb.obstacle_centres(start, velocities, t0, t, centres)
        for j, obstacle in enumerate(obstacles):
            np.testing.assert_array_equal(centres[j], obstacle.centres(np.array([t]))[0])
        kb.barrier_rows(
            ws.frame_p, p_dot, p_acc, ws.J, M_inv, centres, velocities, r_m2, k1, k2, work
        )
        terms = barriers.pair_terms(ws.frame_p, p_dot, p_acc, centres, velocities)
        h = terms.dd - r_m2
        J_pairs = np.tile(ws.J[:, :3, :], (len(obstacles), 1, 1))
        A = barriers.constraint_rows(terms.d[None], J_pairs[None], M_inv[None])[0]
        for kernel, python in [
            (work.d, terms.d), (work.dd, terms.dd), (work.h_dot, terms.h_dot),
            (work.h_ddot, terms.h_ddot), (work.h, h),
            (work.b, barriers.ecbf_bounds(terms, h, k1, k2)), (work.A, A),
        ]:  # fmt: skip
            np.testing.assert_array_equal(kernel, python)


def test_barrier_rows_from_the_kernel_equal_pinocchios(whole_arm: tuple[Robot, Simulator]) -> None:
    """The whole chain (kernel kinematics, M⁻¹ by Cholesky, body motions, rows) against the
    rows from Pinocchio's positions, Jacobians, drifts and computeMinverse: 1e-12 relative to
    the largest entry of each array (M⁻¹ differs by κ(M)·ε, the rest by a few ε)."""
    import pinocchio as pin

    robot, sim = whole_arm
    model, data = robot.model, robot.model.createData()
    ids = [b.frame_id for b in body_frames(robot, sim.scenario)]
    frames, chain = frame_set(model, ids), chain_model(model)
    ws = workspace(chain, frames)
    obstacles = sim.obstacles(0.25)
    centres = np.array([o.centre_at(2.0) for o in obstacles])
    velocities = np.array([o.velocity for o in obstacles])
    r_m2 = sim.plant.pair_radii(obstacles)[0]
    nv, n_bodies = model.nv, len(ids)
    work = kb.row_work(nv, len(r_m2))
    p_dot, p_acc, M_inv = np.zeros((n_bodies, 3)), np.zeros((n_bodies, 3)), np.zeros((nv, nv))
    rng = np.random.default_rng(12)
    for _ in range(50):
        q, v, a_ref = rng.uniform(-3, 3, nv), rng.uniform(-2, 2, nv), rng.uniform(-9, 9, nv)
        assert state_terms(chain, frames, q, v, ws)
        cholesky_inverse(ws.L, M_inv)
        kb.body_motions(ws.J, ws.drift, v, a_ref, p_dot, p_acc)
        kb.barrier_rows(
            ws.frame_p, p_dot, p_acc, ws.J, M_inv, centres, velocities, r_m2, 50.0, 20.0, work
        )
        pin.forwardKinematics(model, data, q, v, np.zeros(nv))
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data, q)
        world = pin.LOCAL_WORLD_ALIGNED
        J = np.array([pin.getFrameJacobian(model, data, f, world)[:3] for f in ids])
        p = np.array([data.oMf[f].translation for f in ids])
        drift = np.array(
            [pin.getFrameClassicalAcceleration(model, data, f, world).linear for f in ids]
        )
        terms = barriers.pair_terms(p, J @ v, J @ a_ref + drift, centres, velocities)
        h = terms.dd - r_m2
        b = barriers.ecbf_bounds(terms, h, 50.0, 20.0)
        reference_M_inv = pin.computeMinverse(model, data, q)
        reference_M_inv = np.triu(reference_M_inv) + np.triu(reference_M_inv, 1).T
        J_pairs = np.tile(J, (len(obstacles), 1, 1))
        A = barriers.constraint_rows(terms.d[None], J_pairs[None], reference_M_inv[None])[0]
        for kernel, python in [(work.h, h), (work.b, b), (work.A, A)]:
            assert relative(kernel, python) <= 1e-12
