"""The filter's QP metric (``qp_metric``): the inertia metric min τ_qpᵀ M⁻¹ τ_qp against a
numerical QP, the kernel against the reference, the identity metric unchanged, and the
Panda's default scenario.

The inertia metric's closed form (whitened rows, ``cbf.SafetyFilter`` with
``metric="inertia"``) is held to Clarabel through qpsolvers with P = M⁻¹ on the states of
logged runs (the UR10 with its wrists locked, the Panda with its fingers locked), to 1e-6
relative; the kernel's filter (``kernel.filter.solve_filter_inertia``) to the reference's on
the same rows and on random multi-row QPs at real M(q), and whole runs on both engines to
1e-9 (``same_run``).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
import qpsolvers
from same_run import assert_same_run

from cbfsweep.core.cbf import CLOSED_FORM, SOLVER_SETTINGS, QpStatus, SafetyFilter
from cbfsweep.core.compiled import simulate_compiled
from cbfsweep.core.config import (
    PANDA_FINGERS,
    RunSpec,
    Scenario,
    run_id,
    scenario_from_dict,
    scenario_hash,
)
from cbfsweep.core.kernel import filter as kf
from cbfsweep.core.metrics import RunResult
from cbfsweep.core.simulate import Simulator

#: Whole runs on both engines: the first compiles the kernel (about a minute).
pytestmark = pytest.mark.slow

#: The inertia metric's closed form against Clarabel, relative to max(|x|, 1 N·m).
CLARABEL_RTOL = 1e-6
#: The kernel's filter against the reference's on the same rows (both exact; rounding only).
KERNEL_RTOL = 1e-9


def _kernel(sim: Simulator, spec: RunSpec) -> RunResult:
    """``spec`` on the kernel as ``Simulator.run`` runs it: its run id, its obstacles built once."""
    rid = run_id(sim.scenario, spec, sim.solver)
    return simulate_compiled(sim, rid, spec, sim.obstacles(spec.r_o))


def panda_default() -> Scenario:
    """``robot = "panda"`` alone, as a scenario file gives it."""
    return scenario_from_dict({"robot": "panda"})


def logged_states(
    simulator: Simulator, spec: RunSpec
) -> list[tuple[np.ndarray, float, np.ndarray, np.ndarray]]:
    """(a, b, τ_nom, M⁻¹) of the end-effector row at every logged state of one run (its
    own gains), with Pinocchio's M⁻¹ at that state."""
    robot, nv = simulator.robot, simulator.robot.nv
    cols = simulator.run(spec).trajectory_columns()
    states = []
    for i in range(len(cols["t"])):
        q = np.array([cols[f"q_{j}"][i] for j in range(nv)])
        v = np.array([cols[f"v_{j}"][i] for j in range(nv)])
        tau_nom, a, b, _ = simulator.control_terms(cols["t"][i], q, v, spec)
        M_inv = np.array(pin.computeMinverse(robot.model, robot.data, q))
        states.append((a, float(b), tau_nom, M_inv))
    return states


@pytest.fixture(scope="module")
def real_states() -> list[tuple[np.ndarray, float, np.ndarray, np.ndarray, tuple[int, ...]]]:
    """States of a UR10 run and a Panda run with the inertia metric (1200 logged each)."""
    out = []
    for scenario, spec in [
        (Scenario(qp_metric="inertia"), RunSpec(0.2, 10.0, 10.0)),
        (panda_default(), RunSpec(0.1, 40.0, 10.0)),
    ]:
        sim = Simulator(scenario)
        out += [(*state, sim.locked) for state in logged_states(sim, spec)]
    return out


#: Clarabel's tolerances when it stops short of :data:`SOLVER_SETTINGS`' 1e-12 (one state of
#: the 2400: InsufficientProgress at 1e-12, solved at 1e-10).
LOOSER = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "tol_ktratio": 1e-8}


def clarabel_inertia(
    a: np.ndarray, b: float, M_inv: np.ndarray, locked: tuple[int, ...]
) -> tuple[np.ndarray | None, bool]:
    """min ½ xᵀ M⁻¹ x s.t. a x ≤ b, x_locked = 0 by Clarabel through qpsolvers (P = M⁻¹),
    and whether it needed the :data:`LOOSER` tolerances."""
    n = len(a)
    A_eq = np.eye(n)[list(locked)] if locked else None
    b_eq = np.zeros(len(locked)) if locked else None
    P = 0.5 * (M_inv + M_inv.T)
    problem = qpsolvers.Problem(P, np.zeros(n), a[None, :], np.array([b]), A_eq, b_eq)
    solution = qpsolvers.solve_problem(problem, solver="clarabel", **SOLVER_SETTINGS["clarabel"])
    if solution.found:
        return solution.x, False
    solution = qpsolvers.solve_problem(problem, solver="clarabel", **LOOSER)
    return (solution.x if solution.found else None), True


def test_the_closed_form_equals_clarabel_with_p_the_inverse_inertia(real_states) -> None:
    """A thousand and more real states, both branches (b < 0 and b ≥ 0), to 1e-6."""
    assert len(real_states) >= 2000
    violated = sum(1 for _, b, *_ in real_states if b < 0.0)
    assert violated >= 400 and len(real_states) - violated >= 400
    worst, looser = 0.0, 0
    for a, b, tau_nom, M_inv, locked in real_states:
        closed = SafetyFilter(len(a), locked, CLOSED_FORM, metric="inertia")
        x, status = closed.solve(a, b, tau_nom, M_inv)
        reference, loosened = clarabel_inertia(a, b, M_inv, locked)
        assert status != QpStatus.FAILED and reference is not None
        worst = max(worst, np.linalg.norm(x - reference) / max(np.linalg.norm(x), 1.0))
        looser += loosened
    assert looser <= len(real_states) // 100
    assert worst <= CLARABEL_RTOL, f"worst relative difference {worst:.2e}"


def test_the_one_row_closed_form_is_m_a_b_over_a_m_a(real_states) -> None:
    """Without locked joints x = M aᵀ b / (a M aᵀ): the force along Jᵀ d that the docs name."""
    for a, b, tau_nom, M_inv, _ in real_states[::50]:
        if b >= 0.0:
            continue
        M = np.linalg.inv(M_inv)
        expected = M @ a * (b / (a @ M @ a))
        x, _ = SafetyFilter(len(a), (), CLOSED_FORM, metric="inertia").solve(a, b, tau_nom, M_inv)
        assert np.linalg.norm(x - expected) <= 1e-9 * max(np.linalg.norm(expected), 1.0)


def test_named_solvers_minimise_the_same_metric(real_states) -> None:
    """``SafetyFilter(..., "clarabel" / "daqp", metric="inertia")`` (H = 2 M⁻¹) agree with the
    closed form on the states where the filter acts."""
    for solver in ("clarabel", "daqp"):
        worst = 0.0
        for a, b, tau_nom, M_inv, locked in real_states[::7]:
            if b >= 0.0:
                continue
            named = SafetyFilter(len(a), locked, solver, metric="inertia")
            closed = SafetyFilter(len(a), locked, CLOSED_FORM, metric="inertia")
            x_named, status = named.solve(a, b, tau_nom, M_inv)
            x_closed, _ = closed.solve(a, b, tau_nom, M_inv)
            assert status == QpStatus.ACTIVE
            worst = max(
                worst, np.linalg.norm(x_named - x_closed) / max(np.linalg.norm(x_closed), 1)
            )
        assert worst <= CLARABEL_RTOL, solver


def kernel_inertia(
    A: np.ndarray, b: np.ndarray, locked: tuple[int, ...], M_inv: np.ndarray
) -> tuple[np.ndarray, int]:
    """The kernel's τ_qp and status with the inertia metric."""
    nv = A.shape[1]
    unlocked = np.ones(nv, dtype=bool)
    unlocked[list(locked)] = False
    x = np.zeros(nv)
    work = kf.filter_work(nv, len(b))
    status = kf.solve_filter_metric(A, b, unlocked, True, M_inv, x, work)
    return x, int(status)


def test_the_kernel_filter_equals_the_reference_on_real_and_multi_row_qps(real_states) -> None:
    """The kernel's whitened path against ``SafetyFilter`` on the real single rows, and on
    QPs of 2–6 rows 2 dᵀ J_k M⁻¹ at random Panda states (random d, the Jacobians of three
    frames, the fingers locked), through the closed form and the active set (daqp there)."""
    for a, b, _, M_inv, locked in real_states[::5]:
        x, status = kernel_inertia(a[None, :], np.array([b]), locked, M_inv)
        closed = SafetyFilter(len(a), locked, CLOSED_FORM, metric="inertia")
        expected, expected_status = closed.solve(a, b, np.zeros(len(a)), M_inv)
        assert status == expected_status
        assert np.linalg.norm(x - expected) <= KERNEL_RTOL * max(np.linalg.norm(expected), 1.0)
    sim = Simulator(panda_default())
    model, data = sim.robot.model, sim.robot.data
    frames = [model.getFrameId(f) for f in ("panda_link4", "panda_link6", "panda_hand_tcp")]
    rng = np.random.default_rng(25)
    multi = 0
    closed = SafetyFilter(model.nv, sim.locked, CLOSED_FORM, metric="inertia")
    for _ in range(40):
        q = pin.randomConfiguration(model)
        M_inv = np.array(pin.computeMinverse(model, data, q))
        pin.computeJointJacobians(model, data, q)
        J = [pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[:3] for f in frames]
        rows = int(rng.integers(2, 7))
        A = np.array([2.0 * rng.normal(size=3) @ J[k % 3] @ M_inv for k in range(rows)])
        b = rng.normal(size=rows) * np.abs(A).sum(axis=1)
        x, status = kernel_inertia(A, b, sim.locked, M_inv)
        expected, expected_status = closed.solve_rows(A, b, np.zeros(model.nv), M_inv)
        assert status == expected_status
        multi += int(np.count_nonzero(b < 0.0) > 1)
        assert np.linalg.norm(x - expected) <= KERNEL_RTOL * max(np.linalg.norm(expected), 1.0)
        if status == QpStatus.ACTIVE:
            assert (A @ x <= b + 1e-9 * (1.0 + np.abs(b))).all()
            assert np.all(x[list(sim.locked)] == 0.0)
    assert multi >= 5


@pytest.mark.parametrize(
    ("scenario", "spec"),
    [
        (Scenario(qp_metric="inertia"), RunSpec(0.2, 10.0, 10.0)),
        (Scenario(qp_metric="inertia", bodies="arm", t_end=3.0, t_move=3.0), RunSpec(0.6, 15, 5)),
        (panda_default(), RunSpec(0.1, 40.0, 10.0)),
    ],
    ids=["ur10-paper", "ur10-whole-arm", "panda-default"],
)
def test_the_kernel_run_equals_the_reference_run(scenario: Scenario, spec: RunSpec) -> None:
    """Whole runs with the inertia metric on both engines, every metric to 1e-9."""
    sim = Simulator(scenario, engine="reference")
    reference = sim.run(spec)
    assert reference.metrics.qp_active_fraction > 0.01
    assert_same_run(_kernel(sim, spec), reference)


def test_the_identity_metric_is_the_paper_filter_bit_for_bit(real_states) -> None:
    """``qp_metric = "identity"`` (the default) is the closed form x_f = a_f b / |a_f|² of
    the paper on every real state, bit for bit, on both engines; the default scenario keeps
    its hash and run ids, and an explicit ``"identity"`` is that scenario."""
    for a, b, tau_nom, M_inv, locked in real_states:
        free = [j for j in range(len(a)) if j not in locked]
        expected = np.zeros(len(a))
        if b < 0.0:
            norm2 = 0.0
            for j in free:
                norm2 = norm2 + a[j] * a[j]
            expected[free] = a[free] * (b / norm2)
        x, _ = SafetyFilter(len(a), locked, CLOSED_FORM).solve(a, b, tau_nom, M_inv)
        np.testing.assert_array_equal(x, expected)
        unlocked = np.ones(len(a), dtype=bool)
        unlocked[list(locked)] = False
        x_kernel = np.zeros(len(a))
        work = kf.filter_work(len(a), 1)
        kf.solve_filter_metric(a[None, :], np.array([b]), unlocked, False, M_inv, x_kernel, work)
        np.testing.assert_array_equal(x_kernel, expected)
    default, explicit = Scenario(), Scenario(qp_metric="identity")
    assert scenario_hash(default) == scenario_hash(explicit) == "d4016b9cc8fc1c9f"
    spec = RunSpec(0.2, 10.0, 10.0)
    assert run_id(default, spec, "closed-form") == run_id(explicit, spec, "closed-form")
    assert run_id(default, spec, "closed-form") == "05b3a153046e530986f72ba7"
    inertia = Scenario(qp_metric="inertia")
    assert scenario_hash(inertia) != scenario_hash(default)
    assert scenario_from_dict(inertia.as_dict()) == inertia


def test_the_panda_default_scenario_has_the_obstacle_on_its_path() -> None:
    """``robot = "panda"`` alone: the whole arm protected, fingers locked, the inertia metric,
    a start pose outside every barrier at the grid's radii, the obstacle on the nominal tool
    path (the unfiltered run collides), and a good run at (κ1, κ2) = (40, 10), r_o = 0.1 m,
    whose meshes stay out of the obstacle."""
    scenario = panda_default()
    assert scenario.qp_metric == "inertia" and scenario.locked_joints == PANDA_FINGERS
    assert scenario.bodies == "arm"
    assert scenario_from_dict(scenario.as_dict()) == scenario
    sim = Simulator(scenario)
    assert [sim.robot.joint_names[i] for i in sim.locked] == list(PANDA_FINGERS)
    centre = sim.obstacle_centre
    path = sim.desired_path
    closest = float(np.min(np.linalg.norm(path - centre, axis=1)))
    start = float(np.linalg.norm(path[0] - centre))
    for r_o in (0.1, 0.15):
        sim.check(RunSpec(r_o, 40.0, 10.0))  # the start pose is outside every barrier
        assert start > r_o + scenario.r_ee + scenario.r_pad
        assert closest < r_o + scenario.r_ee  # the tool sphere would enter the obstacle
    good = sim.run(RunSpec(0.1, 40.0, 10.0))
    assert good.metrics.good_run and good.metrics.qp_active_fraction > 0.01
    assert good.metrics.min_clearance_mesh > 0.0 and not good.metrics.collided_arm


def test_a_stored_scenario_reads_back_without_the_robots_defaults() -> None:
    """``as_dict`` of a Panda scenario holds every field a robot default would fill, so it
    reads back the same with or without them; a stored scenario of an older version (no
    ``bodies`` or ``qp_metric`` key) keeps the class defaults it was written with."""
    for scenario in (panda_default(), panda_default().replace(bodies="ee", qp_metric="identity")):
        values = scenario.as_dict()
        assert scenario_from_dict(values, robot_defaults=False) == scenario
        assert scenario_from_dict(values) == scenario
    older = {"robot": "panda", "frame": "panda_hand", "q0": [0.0, -0.3, 0.0, -2.2, 0, 2, 0.8, 0, 0]}
    kept = scenario_from_dict(older, robot_defaults=False)
    assert kept.bodies == "ee" and kept.qp_metric == "identity" and kept.sweep_angle == math.pi
    assert scenario_from_dict(older).bodies == "arm"
