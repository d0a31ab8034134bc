"""One whole filtered run in one compiled call: the loop of :mod:`cbfsweep.core.reference`.

Each control step k (t_k = k·dt), with the torque held over the step, is
:func:`filtered_step`; at the steps with k mod P = 0 (P the control period, 1 by default) the
controller and the filter act (:func:`control_step`) on the measured state (q̂, v̂)
(:func:`~.signals.measure`: the plant's own (q, v) without delay or noise) and the perceived
obstacles, and their τ is held until the next:

    a_ref = f_k − (K_d v̂ + K_p q̂) [+ ki ∫e dt]                       (:func:`controller_terms`)
    τ_nom = M_c a_ref + C_c v̂ + G_c
    b = ḧ_nom + κ2 ḣ + κ1 h of every body–obstacle pair                 (:func:`barrier_bounds`)
    τ_qp = 0 if every b ≥ 0, else the filter's QP on A = 2 dᵀ J M⁻¹     (:func:`filter_torque`)
    τ = τ_nom − τ_qp (the command),   then at every step, with τ_plant = τ + n_τ[k]:
    q̈ = a_ref − M⁻¹ τ_qp  or, with a plant of its own,
    M_p q̈ + f(v + dt q̈) = τ_plant − C_p v − G_p,  f = b v + c tanh(v / ε)  (:func:`plant_dynamics`)
    v ← v + q̈ dt,  q ← q + v dt (semi-implicit Euler), or RK4 of the plant (:func:`rk4_step`)

and the metrics of :mod:`.metrics` are accumulated (:func:`record_step`) on the plant's state
and the true obstacles (:func:`~.signals.true_distances` when the controller's state or
obstacles are not those). The state is checked
for finiteness at every logged step (k divisible by ``log_every``) as the simulator checks it:
a run that is not finite there stops with that step as its last (RK4 runs are not checked,
as in the simulator). Only the simulator's closed-form path exists here (the filter of
:mod:`.filter`); :mod:`cbfsweep.core.compiled` builds a run's arrays from a ``Simulator``
(and refuses its other solver paths) and turns the outputs into its ``RunResult``; the tests
hold this run to the reference loop (``tests/test_kernel_run.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from numba import njit

from . import barriers as bar
from . import metrics as m
from .dynamics import cholesky_inverse, rnea_forces
from .filter import ACTIVE, INACTIVE, FilterWork, filter_work, solve_filter_metric
from .jit import JIT
from .kinematics import frame_positions, joint_motions, joint_placements
from .model import ChainModel, FrameSet
from .plant import plant_dynamics
from .signals import felt_torque, integral_term, measure, true_distances
from .terms import state_terms
from .workspace import Workspace, workspace

Array = npt.NDArray[np.float64]


class Scene(NamedTuple):
    """What a run needs besides the models (fixed for the run).

    Attributes:
        frames: The body spheres' frames (frame 0: the end-effector sphere).
        q0: Start configuration [rad], (nv,). feedforward: f_k = q̈_d + K_d q̇_d + K_p q_d
            at each step [rad/s²], (steps, nv). kp, kd: PD gains [1/s², 1/s]. dt: Step [s].
        log_every: Steps between logged samples (the finiteness checks).
        centre, velocity: Each obstacle's centre at t0 [m] and velocity [m/s], (obstacles, 3).
        t0: Each obstacle's reference time [s], (obstacles,).
        r_m2: (r_i + r_j + r_pad)² [m²], (pairs,). rsum: r_i + r_j [m], (pairs,).
        k1, k2: ECBF gains [1/s², 1/s]. unlocked: Joints the filter may move, (nv,).
        inertia_metric: The filter minimises τ_qpᵀ M⁻¹ τ_qp, else |τ_qp|² (``qp_metric``).
        p_d: Desired end-effector position at each step and at T_end [m], (steps + 1, 3).
        velocity_limit, effort_limit: URDF limits [rad/s], [N·m], (nv,).
        rk4: RK4 of the plant instead of semi-implicit Euler.
        own_plant: The plant's acceleration from its own model and friction
            (M_p⁻¹(τ + τ_f − C_p v − G_p)), else a_ref − M⁻¹ τ_qp (exact when the plant is
            the controller's model without friction).
        friction_viscous, friction_coulomb: The plant's b [N·m·s/rad] and c [N·m], (nv,).
        ki: Integral gain [1/s³] (0: none). q_d: Desired q at each step [rad], (steps, nv)
            ((0, nv) when ki = 0).
        delay: d [steps]. period: P [steps], ≥ 1.
        torque_noise, q_noise, v_noise: n_τ [N·m], n_q [rad], n_v [rad/s], (steps, nv)
            each, or (0, nv): none.
        seen_centre: Each obstacle's centre at t0 as the filter sees it [m], (obstacles, 3)
            (``r_m2`` holds the radii it sees; ``rsum`` the true ones).
        apart: The controller's state or obstacles may differ from the plant's: the
            metrics' distances are computed apart (:func:`~.signals.true_distances`).
    """

    frames: FrameSet
    q0: Array
    feedforward: Array
    kp: float
    kd: float
    dt: float
    log_every: int
    centre: Array
    velocity: Array
    t0: Array
    r_m2: Array
    rsum: Array
    k1: float
    k2: float
    unlocked: npt.NDArray[np.bool_]
    inertia_metric: bool
    p_d: Array
    velocity_limit: Array
    effort_limit: Array
    rk4: bool
    own_plant: bool
    friction_viscous: Array
    friction_coulomb: Array
    ki: float
    q_d: Array
    delay: int
    period: int
    torque_noise: Array
    q_noise: Array
    v_noise: Array
    seen_centre: Array
    apart: bool


class RunOutputs(NamedTuple):
    """What a run writes (rows past the steps simulated are left as they were).

    Attributes:
        Q, V: State at each step [rad, rad/s], (steps, nv). TAU: Applied τ [N·m], (steps, nv).
        TAU_QP: The filter's τ_qp [N·m], (steps, nv). P: End-effector sphere centre at each
            step and after the last [m], (steps + 1, 3). H: min over pairs of h [m²], (steps,).
        STATUS: QpStatus at each step, int8 (steps,).
        stats, ee_distance, clearance: The accumulators of :mod:`.metrics`.
        q_end, v_end: The state after the last step, (nv,).
    """

    Q: Array
    V: Array
    TAU: Array
    TAU_QP: Array
    P: Array
    H: Array
    STATUS: npt.NDArray[np.int8]
    stats: Array
    ee_distance: Array
    clearance: Array
    q_end: Array
    v_end: Array


class RunWork(NamedTuple):
    """Work arrays of a run: each model's :class:`Workspace`, the rows, the QP's, and
    a_ref, τ_nom, G(q), τ_qp, q̈, τ (nv,), M⁻¹ (nv, nv), ṗ_i, p̈_i (bodies, 3), c_j(t)
    (obstacles, 3), RK4's stages (10, nv), the plant's friction solve: its matrix
    (nv, nv), residual and step (nv,); the measured q̂, v̂, ∫e dt and τ_plant (nv,), and
    the true c_j(t) (obstacles, 3) and |p_i − c_j|² (pairs,)."""

    ws_c: Workspace
    ws_p: Workspace
    rows: bar.RowWork
    qp: FilterWork
    a_ref: Array
    tau_nom: Array
    gravity: Array
    x: Array
    qdd: Array
    tau: Array
    M_inv: Array
    p_dot: Array
    p_acc: Array
    centres: Array
    stages: Array
    friction_matrix: Array
    friction_r: Array
    friction_step: Array
    q_hat: Array
    v_hat: Array
    integral: Array
    tau_plant: Array
    true_centres: Array
    true_dd: Array


@njit(inline="always", **JIT)
def controller_terms(
    model: ChainModel, scene: Scene, k: int, q: Array, v: Array, work: RunWork
) -> None:
    """a_ref = f_k − (K_d v + K_p q) (+ ki ∫e dt: :func:`~.signals.integral_term`), the
    controller's :func:`~.terms.state_terms` at (q, v), τ_nom = M a_ref + (C v + G) and G(q)
    (RNEA at v = 0, a = 0) into ``work``.

    Args:
        model: The controller's model. scene: The run. k: The step.
        q, v: The state it sees [rad, rad/s], (nv,). work: Out: ``a_ref``, ``tau_nom``,
            ``gravity``, ``integral`` and ``ws_c`` (frame positions, Jacobians, drifts, M,
            its Cholesky factor, C v + G).
    """
    ws, f = work.ws_c, scene.feedforward
    n = q.shape[0]
    for i in range(n):
        work.a_ref[i] = f[k, i] - (scene.kd * v[i] + scene.kp * q[i])
    if scene.ki > 0.0:
        hold = scene.period * scene.dt
        integral_term(scene.ki, scene.q_d[k], q, hold, work.integral, work.a_ref)
    state_terms(model, scene.frames, q, v, ws)
    for i in range(n):
        s = ws.nle[i]
        for j in range(n):
            s += ws.M[i, j] * work.a_ref[j]
        work.tau_nom[i] = s
    joint_motions(model, ws.S, ws.zeros, ws.zeros, True, ws.vel, ws.acc)
    rnea_forces(model, ws, ws.zeros, work.gravity)


@njit(inline="always", **JIT)
def barrier_bounds(scene: Scene, t: float, v: Array, work: RunWork) -> bool:
    """c_j(t) as the filter sees them, each sphere's ṗ_i = J_i v and p̈_i = J_i a_ref + J̇_i v,
    then d, h, ḣ, ḧ_nom
    and b = ḧ_nom + κ2 ḣ + κ1 h of every pair (:mod:`.barriers`) into ``work.rows``.

    Args:
        scene: The run. t: Time [s]. v: Joint velocities [rad/s], (nv,).
        work: ``ws_c`` and ``a_ref`` from :func:`controller_terms`; out: ``centres``,
            ``p_dot``, ``p_acc``, ``rows``.

    Returns:
        Whether the filter wakes: some b < 0 (or NaN).
    """
    ws, rows = work.ws_c, work.rows
    bar.obstacle_centres(scene.seen_centre, scene.velocity, scene.t0, t, work.centres)
    bar.body_motions(ws.J, ws.drift, v, work.a_ref, work.p_dot, work.p_acc)
    bar.pair_terms(
        ws.frame_p, work.p_dot, work.p_acc, work.centres, scene.velocity, rows.d, rows.dd,
        rows.h_dot, rows.h_ddot,
    )  # fmt: skip
    bar.ecbf_bounds(
        rows.dd, rows.h_dot, rows.h_ddot, scene.r_m2, scene.k1, scene.k2, rows.h, rows.b
    )
    for r in range(rows.b.shape[0]):  # noqa: SIM110 (no generators in numba)
        if not rows.b[r] >= 0.0:
            return True
    return False


@njit(inline="always", **JIT)
def filter_torque(scene: Scene, work: RunWork) -> int:
    """τ_qp of a step whose filter woke: M⁻¹ from the Cholesky factor, the rows
    A_k = 2 d_kᵀ J_i M⁻¹, then :func:`~.filter.solve_filter_metric` on A τ_qp ≤ b.

    Args:
        scene: The run (its ``unlocked`` joints and metric). work: ``ws_c`` and ``rows`` of
            the step; out: ``M_inv``, ``rows.A``, ``x`` (τ_qp [N·m], 0 unless the status is ACTIVE).

    Returns:
        The QpStatus.
    """
    ws, rows = work.ws_c, work.rows
    cholesky_inverse(ws.L, work.M_inv)
    bar.constraint_rows(rows.d, ws.J, work.M_inv, rows.sj, rows.A)
    status = solve_filter_metric(
        rows.A, rows.b, scene.unlocked, scene.inertia_metric, work.M_inv, work.x, work.qp
    )
    if status != ACTIVE:
        for j in range(work.x.shape[0]):
            work.x[j] = 0.0
    return status


@njit(inline="always", **JIT)
def plant_acceleration(
    plant: ChainModel, scene: Scene, k: int, q: Array, v: Array, status: int, work: RunWork
) -> None:
    """τ_plant = τ + n_τ[k] into ``work.tau_plant`` and the plant's q̈ into ``work.qdd``:
    :func:`plant_dynamics` with ``scene.own_plant``, else a_ref − M⁻¹ τ_qp (M⁻¹ τ_qp summed
    from column 0 in order, as ``barriers.matvec``) when the filter acted and a_ref when not.

    Args:
        plant: The plant's model. scene: The run. k: The step. q, v: State, (nv,).
        status: The QpStatus. work: ``tau``, ``x``, ``a_ref``, ``M_inv`` of the step; out:
            ``tau_plant``, ``qdd``.
    """
    n = q.shape[0]
    felt_torque(k, work.tau, scene.torque_noise, work.tau_plant)
    if scene.own_plant:
        plant_dynamics(
            plant, q, v, work.tau_plant, scene.friction_viscous, scene.friction_coulomb, scene.dt,
            work.ws_p, work.friction_matrix, work.friction_r, work.friction_step,
        )  # fmt: skip
        for i in range(n):
            work.qdd[i] = work.ws_p.qdd[i]
        return
    for i in range(n):
        if status == ACTIVE:
            s = work.M_inv[i, 0] * work.x[0]
            for j in range(1, n):
                s = s + work.M_inv[i, j] * work.x[j]
            work.qdd[i] = work.a_ref[i] - s
        else:
            work.qdd[i] = work.a_ref[i]


@njit(inline="always", **JIT)
def rk4_step(plant: ChainModel, scene: Scene, q: Array, v: Array, dt: float, work: RunWork) -> None:
    """One RK4 step of f(q, v) = :func:`plant_dynamics`, τ = ``work.tau_plant`` held
    (``reference.rk4_step``, its order of operations):

        a1 = f(q, v);  (q2, v2) = (q + dt/2 v, v + dt/2 a1);  a2 = f(q2, v2);
        (q3, v3) = (q + dt/2 v2, v + dt/2 a2);  a3 = f(q3, v3);  (q4, v4) = (q + dt v3, v + dt a3)
        q ← q + dt/6 (v + 2 v2 + 2 v3 + v4),   v ← v + dt/6 (a1 + 2 a2 + 2 a3 + a4)

    Args:
        plant: The plant's model. scene: The run (its friction).
        q, v: State, updated in place, (nv,). dt: Step [s].
        work: ``tau_plant``; ``stages`` rows hold q2, v2, q3, v3, q4, v4, a1, a2, a3, a4.
    """
    n, st, ws = q.shape[0], work.stages, work.ws_p
    b, c = scene.friction_viscous, scene.friction_coulomb
    J, r, step = work.friction_matrix, work.friction_r, work.friction_step
    half, sixth = 0.5 * dt, dt / 6.0
    plant_dynamics(plant, q, v, work.tau_plant, b, c, 0.0, ws, J, r, step)
    for i in range(n):
        st[6, i] = ws.qdd[i]
        st[0, i], st[1, i] = q[i] + half * v[i], v[i] + half * st[6, i]
    plant_dynamics(plant, st[0], st[1], work.tau_plant, b, c, 0.0, ws, J, r, step)
    for i in range(n):
        st[7, i] = ws.qdd[i]
        st[2, i], st[3, i] = q[i] + half * st[1, i], v[i] + half * st[7, i]
    plant_dynamics(plant, st[2], st[3], work.tau_plant, b, c, 0.0, ws, J, r, step)
    for i in range(n):
        st[8, i] = ws.qdd[i]
        st[4, i], st[5, i] = q[i] + dt * st[3, i], v[i] + dt * st[8, i]
    plant_dynamics(plant, st[4], st[5], work.tau_plant, b, c, 0.0, ws, J, r, step)
    for i in range(n):
        st[9, i] = ws.qdd[i]
        q[i] = q[i] + sixth * (v[i] + (st[1, i] + st[1, i]) + (st[3, i] + st[3, i]) + st[5, i])
        v[i] = v[i] + sixth * (st[6, i] + (st[7, i] + st[7, i]) + (st[8, i] + st[8, i]) + st[9, i])


@njit(inline="always", **JIT)
def record_step(
    k: int, q: Array, v: Array, status: int, woke: bool, p: Array, dd: Array, scene: Scene,
    work: RunWork, out: RunOutputs,
) -> None:  # fmt: skip
    """Write step k's q, v, τ, τ_qp, p_ee, min h and status into ``out`` and add it to the
    accumulators (:func:`~.metrics.stats_update`, :func:`~.metrics.distances_update`).

    Args:
        k: The step. q, v: The plant's state at step k, (nv,). status: QpStatus (held over
            the period). woke: Some b < 0 (the controller acted at k). p: The body spheres'
            true centres [m], (bodies, 3). dd: Their true |p_i − c_j|² [m²], (pairs,).
        scene: The run. work: The step's terms. out: The run's outputs.
    """
    for i in range(q.shape[0]):
        out.Q[k, i], out.V[k, i] = q[i], v[i]
        out.TAU[k, i], out.TAU_QP[k, i] = work.tau[i], work.x[i]
    for c in range(3):
        out.P[k, c] = p[0, c]
    out.STATUS[k] = status
    out.H[k] = m.stats_update(
        k, v, work.tau, work.gravity, p[0], scene.p_d[k], work.rows.h, status, woke,
        scene.velocity_limit, scene.effort_limit, out.stats,
    )  # fmt: skip
    n_bodies = scene.frames.joint.shape[0]
    m.distances_update(dd, scene.rsum, n_bodies, out.ee_distance, out.clearance)


@njit(inline="always", **JIT)
def control_step(
    controller: ChainModel, scene: Scene, k: int, q: Array, v: Array, work: RunWork,
    out: RunOutputs,
) -> tuple[int, bool]:  # fmt: skip
    """The controller and the filter at step k on the state they see (the plant's (q, v),
    or :func:`~.signals.measure`'s when ``scene.apart``): τ = τ_nom − τ_qp into ``work.tau``.

    Args:
        controller: Its model. scene: The run. k: The step. q, v: The plant's state, (nv,).
        work: Work arrays. out: Outputs (the states of the steps before k).

    Returns:
        (QpStatus, whether the filter woke).
    """
    qc, vc = q, v
    if scene.apart:
        measure(
            k, scene.delay, q, v, out.Q, out.V, scene.q_noise, scene.v_noise, work.q_hat,
            work.v_hat,
        )  # fmt: skip
        qc, vc = work.q_hat, work.v_hat
    controller_terms(controller, scene, k, qc, vc, work)
    woke = barrier_bounds(scene, k * scene.dt, vc, work)
    status = INACTIVE
    if woke:
        status = filter_torque(scene, work)
    else:
        for j in range(work.x.shape[0]):
            work.x[j] = 0.0
    for i in range(q.shape[0]):
        work.tau[i] = work.tau_nom[i] - work.x[i]
    return status, woke


@njit(inline="always", **JIT)
def filtered_step(
    controller: ChainModel, plant: ChainModel, scene: Scene, k: int, q: Array, v: Array,
    work: RunWork, out: RunOutputs,
) -> bool:  # fmt: skip
    """Step k of the run (see the module docstring); q, v advance in place.

    Args:
        controller, plant: The models. scene: The run. k: The step.
        q, v: The state at step k [rad, rad/s], (nv,). work: Work arrays. out: Outputs.

    Returns:
        False when the state at a logged step is not finite (the run stops after step k).
    """
    status, woke = INACTIVE, False
    if k % scene.period == 0:
        status, woke = control_step(controller, scene, k, q, v, work, out)
    else:  # held: τ, τ_qp and their status from the last evaluation
        status = int(out.STATUS[k - 1])
    plant_acceleration(plant, scene, k, q, v, status, work)
    p, dd = work.ws_c.frame_p, work.rows.dd
    if scene.apart:
        ws = work.ws_p
        true_distances(
            plant, scene.frames, q, scene.centre, scene.velocity, scene.t0, k * scene.dt,
            ws.R, ws.p, ws.frame_p, work.true_centres, work.true_dd,
        )  # fmt: skip
        p, dd = ws.frame_p, work.true_dd
    record_step(k, q, v, status, woke, p, dd, scene, work, out)
    if not scene.rk4 and k % scene.log_every == 0:
        for i in range(q.shape[0]):
            if not (np.isfinite(q[i]) and np.isfinite(v[i])):
                return False
    if scene.rk4:
        rk4_step(plant, scene, q, v, scene.dt, work)
    else:
        for i in range(q.shape[0]):
            v[i] = v[i] + work.qdd[i] * scene.dt
            q[i] = q[i] + v[i] * scene.dt
    return True


@njit(inline="always", **JIT)
def last_sample(
    controller: ChainModel, scene: Scene, q: Array, work: RunWork, out: RunOutputs
) -> None:
    """The state after the last step: p_ee into ``out.P[steps]`` and its distances to the
    obstacles at T_end into the accumulators.

    Args:
        controller: The model of the body frames. scene: The run. q: Final q, (nv,).
        work: Work arrays. out: Outputs.
    """
    steps = scene.feedforward.shape[0]
    ws, rows = work.ws_c, work.rows
    joint_placements(controller, q, ws.R, ws.p)
    frame_positions(scene.frames, ws.R, ws.p, ws.frame_p)
    for c in range(3):
        out.P[steps, c] = ws.frame_p[0, c]
    bar.obstacle_centres(scene.centre, scene.velocity, scene.t0, steps * scene.dt, work.centres)
    bar.pair_terms(
        ws.frame_p, work.p_dot, work.p_acc, work.centres, scene.velocity, rows.d, rows.dd,
        rows.h_dot, rows.h_ddot,
    )  # fmt: skip
    n_bodies = scene.frames.joint.shape[0]
    m.distances_update(rows.dd, scene.rsum, n_bodies, out.ee_distance, out.clearance)


@njit(**JIT)
def filtered_run(
    controller: ChainModel, plant: ChainModel, scene: Scene, work: RunWork, out: RunOutputs
) -> int:
    """Simulate one filtered run from (q0, v = 0), every step by :func:`filtered_step`.

    Args:
        controller, plant: The controller's and the plant's models (may be the same).
        scene: The run's constants. work: :func:`run_work`. out: :func:`run_outputs`.

    Returns:
        The steps simulated: ``steps``, or k + 1 when the state at logged step k was not
        finite (then ``out.P[k + 1]`` and the final state are not written).
    """
    steps = scene.feedforward.shape[0]
    q, v = out.q_end, out.v_end
    for i in range(q.shape[0]):
        q[i], v[i] = scene.q0[i], 0.0
    m.reset_stats(out.stats, out.ee_distance, out.clearance)
    for k in range(steps):
        if not filtered_step(controller, plant, scene, k, q, v, work, out):
            return k + 1
    last_sample(controller, scene, q, work, out)
    return steps


def run_work(controller: ChainModel, plant: ChainModel, frames: FrameSet, pairs: int) -> RunWork:
    """Zeroed work arrays of a run with ``pairs`` body–obstacle pairs."""
    nv, bodies = controller.parent.shape[0], frames.joint.shape[0]
    obstacles = pairs // bodies
    a_ref, tau_nom, gravity, x, qdd, tau = (np.zeros(nv) for _ in range(6))
    q_hat, v_hat, integral, tau_plant = (np.zeros(nv) for _ in range(4))
    return RunWork(
        workspace(controller, frames), workspace(plant, frames), bar.row_work(nv, pairs),
        filter_work(nv, pairs), a_ref, tau_nom, gravity, x, qdd, tau, np.zeros((nv, nv)),
        np.zeros((bodies, 3)), np.zeros((bodies, 3)), np.zeros((obstacles, 3)),
        np.zeros((10, nv)), np.zeros((nv, nv)), np.zeros(nv), np.zeros(nv), q_hat, v_hat,
        integral, tau_plant, np.zeros((obstacles, 3)), np.zeros(pairs),
    )  # fmt: skip


def run_outputs(steps: int, nv: int, obstacles: int, pairs: int) -> RunOutputs:
    """Output arrays of a run of ``steps`` steps (NaN until written)."""
    Q, V, TAU, TAU_QP = (np.full((steps, nv), np.nan) for _ in range(4))
    return RunOutputs(
        Q, V, TAU, TAU_QP, np.full((steps + 1, 3), np.nan), np.full(steps, np.nan),
        np.zeros(steps, dtype=np.int8), np.zeros(m.N_STATS), np.zeros(obstacles),
        np.zeros(pairs), np.zeros(nv), np.zeros(nv),
    )  # fmt: skip


__all__ = [
    "RunOutputs",
    "RunWork",
    "Scene",
    "filtered_run",
    "run_outputs",
    "run_work",
]
