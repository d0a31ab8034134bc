"""The reference control loop: one run, step by step, in Pinocchio and numpy.

Each control step k (t_k = k·dt) of a run (r_o, κ1, κ2) is the equations of docs/scenario.md
in order, with the torque held over the step (zero-order hold):

    a_ref = q̈_d − K_d(q̇ − q̇_d) − K_p(q − q_d) = f_k − (K_d q̇ + K_p q)          (controller)
    p_i, ṗ_i = J_i q̇, p̈_i,nom = J_i a_ref + J̇_i q̇ of each body sphere   (forwardKinematics)
    τ_nom = M a_ref + C q̇ + G = RNEA(q, q̇, a_ref),   G(q) = RNEA(q, 0, 0)   (computed torque)
    h, ḣ, b = ḧ_nom + κ2 ḣ + κ1 h of every body–obstacle pair   (barriers.pair_terms, ecbf_bounds)
    τ_qp = 0 without a QP if every b ≥ 0 (closed-form path), else the QP with the rows
           A_k = 2 d_kᵀ J_i M⁻¹ (barriers.constraint_rows, cbf.SafetyFilter.solve_batch)
    τ = τ_nom − τ_qp
    q̈ = M⁻¹(τ − C q̇ − G) = a_ref − M⁻¹ τ_qp,   q̇ ← q̇ + q̈ dt,   q ← q + q̇ dt  (semi-implicit Euler)

Computed torque cancels the dynamics, so the plant's M⁻¹(τ − C q̇ − G) is a_ref − M⁻¹ τ_qp
exactly: J_i and M⁻¹ are computed only at a step that calls the QP (every step with a named
solver). With ``integrator = "rk4"`` the plant is RK4 of q̈ = ABA(q, q̇, τ) (:func:`rk4_step`)
instead. A plant that is not the model (``[scenario.plant]``, :class:`TruePlant`) has its own
dynamics and friction f(q̇) = b q̇ + c tanh(q̇ / ε): semi-implicit Euler solves
M_p q̈ + f(q̇ + dt q̈) = τ − C_p q̇ − G_p (:func:`true_acceleration`), RK4 takes ABA of the
plant's model with τ − f at each stage. The state of every logged step (k divisible by
``log_every``) is checked on the Euler path: a run that is not finite there stops, with
k + 1 steps done.

With imperfect signals (:class:`Signals`: a control period P, a delay d, measurement and
torque noise, a perceived obstacle, an integral term; ``cbfsweep.core.plant``), the controller
and the filter act at the steps with k mod P = 0 only, on the measurement of step
max(k − d, 0) (q_j + n_q[j], v_j + n_v[j]) and the perceived obstacles, and their τ is held
until the next; the plant feels τ + n_τ[k] and the clearance metrics take its own sphere
centres and the true obstacles. This loop is the reference the compiled kernel
(:mod:`cbfsweep.core.kernel.run`) is held to, and the engine for what the kernel does not
cover (a named QP solver, effort limits in the QP).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from .barriers import MovingSphere, constraint_rows, ecbf_bounds, matvec, pair_terms
from .cbf import CLOSED_FORM, QpStatus, SafetyFilter
from .kernel.plant import COULOMB_EPSILON, NEWTON_ITERATIONS, NEWTON_TOLERANCE
from .plant import PlantNoise

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Signals:
    """The controller's integral term and what stands between the plant and the controller
    (``[scenario.plant]``'s signal fields; the nominal: none of them).

    Attributes:
        ki: Integral gain [1/s³]. q_d: Desired q at each step [rad], (steps, nv) (read when
            ki > 0).
        delay: d [steps]. period: P [steps].
        noise: n_τ [N·m], n_q [rad], n_v [rad/s], each (steps, nv) or (0, nv): none.
        centre_error: Perceived minus true centre of every obstacle [m], (3,).
        radius_error: Perceived minus true radius [m].
        apart: The controller's state or obstacles may differ from the plant's.
    """

    ki: float
    q_d: Array
    delay: int
    period: int
    noise: PlantNoise
    centre_error: Array
    radius_error: float
    apart: bool


@dataclass(frozen=True)
class TruePlant:
    """The simulated robot where it is not the controller's model (``[scenario.plant]``).

    Attributes:
        model: Its Pinocchio model (``Robot.plant_model``: a payload, scaled link masses).
        friction_viscous, friction_coulomb: b [N·m·s/rad] and c [N·m] per joint, (nv,).
    """

    model: pin.Model
    friction_viscous: Array
    friction_coulomb: Array

    def friction(self, v: Array) -> tuple[Array, Array]:
        """f(v) = b v + c tanh(v / ε) [N·m] and its slope f′(v) [N·m·s/rad], each (nv,)."""
        smooth = np.tanh(v / COULOMB_EPSILON)
        b, c = self.friction_viscous, self.friction_coulomb
        return b * v + c * smooth, b + c / COULOMB_EPSILON * (1.0 - smooth * smooth)


@dataclass(frozen=True)
class Plant:
    """Everything a run needs that does not depend on (r_o, κ1, κ2); the run's obstacles,
    built with its r_o, come with the run (:func:`reference_run`).

    Attributes:
        model: The robot (with the body frames added).
        frame_ids: Each body sphere's frame; body 0 is the end-effector sphere.
        body_radii: r_i [m]. r_pad: Padding [m].
        q0: Start configuration [rad], (nv,). feedforward: f_k = q̈_d + K_d q̇_d + K_p q_d
            [rad/s²], (steps, nv).
        kp, kd: PD gains [1/s², 1/s]. dt: Step [s]. log_every: Steps between logged samples.
        rk4: RK4 plant (ABA at each stage) instead of semi-implicit Euler.
        qp: The safety filter (its solver path and effort limits).
        true_plant: The simulated robot where it is not the model; None: it is the model.
        signals: The integral term, delay, period, noise and perception; None: none.
    """

    model: pin.Model
    frame_ids: tuple[int, ...]
    body_radii: tuple[float, ...]
    r_pad: float
    q0: Array
    feedforward: Array
    kp: float
    kd: float
    dt: float
    log_every: int
    rk4: bool
    qp: SafetyFilter
    true_plant: TruePlant | None = None
    signals: Signals | None = None

    @property
    def steps(self) -> int:
        return len(self.feedforward)

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    @property
    def skips_when_safe(self) -> bool:
        """τ_qp = 0 is the exact optimum when every b ≥ 0 (the closed-form path): no QP then."""
        return self.qp.solver == CLOSED_FORM

    def pair_radii(self, obstacles: Sequence[MovingSphere]) -> tuple[Array, Array]:
        """(r_i + r̂_j + r_pad)² [m²] (r̂_j the radius the filter sees: r_j plus the signals'
        radius error) and r_i + r_j [m] of every pair (pair k = j·bodies + i), shape (pairs,)
        each, for a run's ``obstacles`` (obstacle 0 of the run's r_o)."""
        radii = [o.radius for o in obstacles]
        seen = radii
        if self.signals is not None and self.signals.radius_error != 0.0:
            seen = [r + self.signals.radius_error for r in radii]
        pairs = [(i, j) for j in range(len(radii)) for i in range(len(self.body_radii))]
        r_m = np.array([(self.body_radii[i] + seen[j]) + self.r_pad for i, j in pairs])
        return r_m * r_m, np.array([self.body_radii[i] + radii[j] for i, j in pairs])


def obstacle_centres(obstacles: Sequence[MovingSphere], t: Array) -> Array:
    """Each obstacle's centre at each time of ``t`` [s], shape (len(t), obstacles, 3) [m]."""
    return np.stack([o.centres(np.asarray(t, dtype=float)) for o in obstacles], axis=1)


@dataclass
class Trace:
    """What one run logged at every step (the metrics and the trajectory read it).

    Attributes:
        q, v, a_ref: State [rad, rad/s] and reference acceleration [rad/s²] at each step,
            (done, nv).
        tau_qp: The filter's torque [N·m], (done, nv). tau: Applied torque τ_nom − τ_qp [N·m],
            (done, nv). gravity: G(q) [N·m], (done, nv).
        p: End-effector sphere centre [m] at each step and after the last, (done + 1, 3); the
            last row is NaN when the run is not finite.
        h_min: min over pairs of h [m²], (done,). status: :class:`QpStatus` of each step.
        clearance: min over the steps (and the state after the last, when finite) of each
            pair's sphere clearance |d| − r_i − r_j [m], (pairs,).
        done: Steps simulated (less than ``steps`` when the state stopped being finite).
        finite: The state stayed finite.
        q_end, v_end: The state after the last step done, (nv,).
    """

    q: Array
    v: Array
    a_ref: Array
    tau_qp: Array
    tau: Array
    gravity: Array
    p: Array
    h_min: Array
    status: npt.NDArray[np.int8]
    clearance: Array
    done: int
    finite: bool
    q_end: Array
    v_end: Array


class StateTerms(NamedTuple):
    """Pinocchio's terms of one state (q, q̇) with the reference acceleration a_ref.

    Attributes:
        p, p_dot, p_acc: Each body sphere's centre [m], velocity J_i q̇ [m/s] and nominal
            acceleration J_i a_ref + J̇_i q̇ [m/s²], world-aligned, (bodies, 3).
        tau_nom: M(q) a_ref + C(q, q̇) q̇ + G(q) [N·m], (nv,). gravity: G(q) [N·m], (nv,).
    """

    p: Array
    p_dot: Array
    p_acc: Array
    tau_nom: Array
    gravity: Array


def state_terms(
    model: pin.Model, data: pin.Data, frame_ids: tuple[int, ...], q: Array, v: Array, a: Array
) -> StateTerms:
    """The body spheres' kinematics and the computed torque at (q [rad], q̇ [rad/s]), each
    (nv,), with a = a_ref [rad/s²]: one ``forwardKinematics(q, q̇, a)`` and three frame calls
    per body (a frame's classical acceleration is J a + J̇ q̇), then RNEA at (q, q̇, a), which
    is M a + C q̇ + G, and at (q, 0, 0), which is G."""
    world = pin.LOCAL_WORLD_ALIGNED
    pin.forwardKinematics(model, data, q, v, a)
    p = np.array([pin.updateFramePlacement(model, data, f).translation for f in frame_ids])
    p_dot = np.array([pin.getFrameVelocity(model, data, f, world).linear for f in frame_ids])
    p_acc = np.array(
        [pin.getFrameClassicalAcceleration(model, data, f, world).linear for f in frame_ids]
    )
    tau_nom = pin.rnea(model, data, q, v, a)
    gravity = pin.computeGeneralizedGravity(model, data, q)
    return StateTerms(p, p_dot, p_acc, tau_nom, gravity)


def filter_torque(
    plant: Plant, data: pin.Data, q: Array, d: Array, b: Array, tau_nom: Array
) -> tuple[Array, QpStatus, Array]:
    """τ_qp [N·m], (nv,), the step's status and M⁻¹ [1/(kg·m²)], (nv, nv), at q [rad].

    Each body sphere's translational Jacobian J_i (world-aligned, (3, nv)) and M⁻¹ from
    Pinocchio give the rows A_k = 2 d_kᵀ J_i M⁻¹ of every pair
    (:func:`~cbfsweep.core.barriers.constraint_rows`), and the filter solves
    min |τ_qp|² (or τ_qpᵀ M⁻¹ τ_qp, ``qp_metric = "inertia"``) s.t. A τ_qp ≤ b
    (:meth:`~cbfsweep.core.cbf.SafetyFilter.solve_batch`, a batch of one). τ_qp is the
    solution only when the filter acted (status ACTIVE), else 0.

    Args:
        d: p_i − c_j of every pair [m], (pairs, 3). b: The bounds [m²/s²], (pairs,).
        tau_nom: τ_nom [N·m], (nv,) (the effort limits' bounds).
    """
    model, nv = plant.model, plant.nv
    pin.computeJointJacobians(model, data, q)
    world = pin.LOCAL_WORLD_ALIGNED
    J = np.array(
        [pin.getFrameJacobian(model, data, f, world)[:3] for f in plant.frame_ids]
    )  # (bodies, 3, nv)
    M_inv = pin.computeMinverse(model, data, q)
    J_pairs = np.tile(J, (len(d) // len(J), 1, 1))  # pair k = j·bodies + i
    A = constraint_rows(d[None], J_pairs[None], M_inv[None])
    x, status = plant.qp.solve_batch(A, b[None], tau_nom[None], M_inv[None])
    acted = QpStatus(int(status[0]))
    tau_qp = x[0] if acted == QpStatus.ACTIVE else np.zeros(nv)
    return tau_qp, acted, M_inv


def rk4_step(
    model: pin.Model, data: pin.Data, q: Array, v: Array, tau: Array, dt: float,
    true_plant: TruePlant | None = None,
) -> tuple[Array, Array]:  # fmt: skip
    """One RK4 step [s] of q̈ = ABA(q, q̇, τ) with τ [N·m] held; q, v, tau (nv,). With a
    ``true_plant``, ABA of its model with τ − f(q̇) at each stage (``model``, ``data``: its).

    a1 = ABA(q, v),                  (q2, v2) = (q + dt/2 v,  v + dt/2 a1)
    a2 = ABA(q2, v2),                (q3, v3) = (q + dt/2 v2, v + dt/2 a2)
    a3 = ABA(q3, v3),                (q4, v4) = (q + dt v3,   v + dt a3)
    a4 = ABA(q4, v4)
    q ← q + dt/6 (v + 2 v2 + 2 v3 + v4),   v ← v + dt/6 (a1 + 2 a2 + 2 a3 + a4)
    """

    def aba(q: Array, v: Array) -> Array:
        if true_plant is None:
            return np.asarray(pin.aba(model, data, q, v, tau))
        return np.asarray(pin.aba(model, data, q, v, tau - true_plant.friction(v)[0]))

    half, sixth = 0.5 * dt, dt / 6.0
    a1 = aba(q, v)
    q2, v2 = q + half * v, v + half * a1
    a2 = aba(q2, v2)
    q3, v3 = q + half * v2, v + half * a2
    a3 = aba(q3, v3)
    q4, v4 = q + dt * v3, v + dt * a3
    a4 = aba(q4, v4)
    q_next = q + sixth * (v + (v2 + v2) + (v3 + v3) + v4)
    v_next = v + sixth * (a1 + (a2 + a2) + (a3 + a3) + a4)
    return q_next, v_next


def true_acceleration(
    true_plant: TruePlant, data: pin.Data, q: Array, v: Array, tau: Array, dt: float
) -> Array:
    """The simulated robot's q̈ [rad/s²], (nv,), with its friction at the step's end velocity:
    the a of M_p a + f(v + dt a) = τ − C_p v − G_p, by Newton's method from the solution
    linearised at v (exact at once without Coulomb friction), with a halving line search.

    Args:
        true_plant: The plant. data: Its model's data. q, v: State, (nv,).
        tau: Applied torque [N·m], (nv,). dt: Step [s].
    """
    model = true_plant.model
    M = np.asarray(pin.crba(model, data, q))
    M = np.triu(M) + np.triu(M, 1).T
    rhs = np.asarray(pin.nonLinearEffects(model, data, q, v))
    rhs = tau - rhs
    f, slope = true_plant.friction(v)
    a = np.linalg.solve(M + dt * np.diag(slope), rhs - f)

    def residual(a: Array) -> Array:
        return M @ a + true_plant.friction(v + dt * a)[0] - rhs

    r = residual(a)
    scale = 1.0 + np.abs(rhs).max()
    for _ in range(NEWTON_ITERATIONS):
        norm = np.abs(r).max()
        if not norm > NEWTON_TOLERANCE * scale:
            break
        step = np.linalg.solve(M + dt * np.diag(true_plant.friction(v + dt * a)[1]), r)
        t = 1.0
        while t > 1e-9:
            trial = residual(a - t * step)
            if np.abs(trial).max() < norm:
                a, r = a - t * step, trial
                break
            t *= 0.5
        else:
            break
    return np.asarray(a)


class _Log:
    """The arrays a run writes at each step, allocated for every step of the plant.

    Attributes: as :class:`Trace` (q, v, a_ref, tau_qp, tau, gravity (steps, nv); p
    (steps + 1, 3); h_min, status (steps,); clearance (pairs,), a running minimum).
    """

    def __init__(self, steps: int, nv: int, n_pairs: int) -> None:
        self.q, self.v, self.a_ref, self.tau, self.gravity = (
            np.empty((steps, nv)) for _ in range(5)
        )
        self.tau_qp = np.zeros((steps, nv))
        self.p = np.empty((steps + 1, 3))
        self.h_min = np.empty(steps)
        self.status = np.zeros(steps, dtype=np.int8)
        self.clearance = np.full(n_pairs, np.inf)

    def clear(self, gap: Array) -> None:
        """Lower each pair's clearance to ``gap`` [m], (pairs,), ignoring NaN."""
        np.fmin(self.clearance, gap, out=self.clearance)

    def trace(self, done: int, finite: bool, q_end: Array, v_end: Array) -> Trace:
        """The first ``done`` steps as a :class:`Trace`."""
        return Trace(
            q=self.q[:done],
            v=self.v[:done],
            a_ref=self.a_ref[:done],
            tau_qp=self.tau_qp[:done],
            tau=self.tau[:done],
            gravity=self.gravity[:done],
            p=self.p[: done + 1],
            h_min=self.h_min[:done],
            status=self.status[:done],
            clearance=self.clearance,
            done=done,
            finite=finite,
            q_end=q_end,
            v_end=v_end,
        )


class Control(NamedTuple):
    """The controller's and the filter's output at one evaluation, held until the next.

    Attributes:
        tau: The command τ_nom − τ_qp [N·m], (nv,). tau_qp: [N·m], (nv,).
        qdd: a_ref − M⁻¹ τ_qp [rad/s²], (nv,) (the plant's q̈ when it is the model).
        a_ref: [rad/s²], (nv,). gravity: G at the state seen [N·m], (nv,).
        status: The QpStatus. p: The body spheres' centres at the state seen [m], (bodies, 3).
        h_min: min over pairs of h [m²]. dd: |p_i − c_j|² of the state seen and the
            obstacles seen [m²], (pairs,).
    """

    tau: Array
    tau_qp: Array
    qdd: Array
    a_ref: Array
    gravity: Array
    status: int
    p: Array
    h_min: float
    dd: Array


def control(
    plant: Plant, data: pin.Data, k: int, q: Array, v: Array, a_ref: Array,
    seen: tuple[Array, Array], r_m2: Array, gains: tuple[float, float], filter_on: bool,
) -> Control:  # fmt: skip
    """The controller and the filter at step k on the state (q, v) [rad, rad/s] they see,
    with a_ref [rad/s²], (nv,), and the obstacles they see, ``seen`` = (c_j [m], ċ_j [m/s]),
    (obstacles, 3) each; ``gains``: (κ1, κ2); ``filter_on`` False: τ_qp = 0, no QP."""
    s = state_terms(plant.model, data, plant.frame_ids, q, v, a_ref)
    tau_nom = s.tau_nom
    terms = pair_terms(s.p, s.p_dot, s.p_acc, *seen)
    h = terms.dd - r_m2
    b = ecbf_bounds(terms, h, *gains)
    tau_qp, qdd, status = np.zeros(plant.nv), a_ref, QpStatus.INACTIVE
    if filter_on and not (plant.skips_when_safe and b.min() >= 0.0):
        tau_qp, status, M_inv = filter_torque(plant, data, q, terms.d, b, tau_nom)
        if status == QpStatus.ACTIVE:
            qdd = a_ref - matvec(M_inv[None], tau_qp[None])[0]
    tau = tau_nom - tau_qp
    return Control(tau, tau_qp, qdd, a_ref, s.gravity, int(status), s.p, h.min(), terms.dd)


def measured(plant: Plant, log: _Log, k: int, q: Array, v: Array) -> tuple[Array, Array]:
    """The state the controller sees at step k: the measurement of step j = max(k − d, 0),
    (q_j + n_q[j], v_j + n_v[j]), from the plant's state (q, v) at k or the log's at j < k."""
    signals = plant.signals
    if signals is None or not signals.apart:
        return q, v
    j = max(k - signals.delay, 0)
    q_j, v_j = (q, v) if j == k else (log.q[j], log.v[j])
    noise = signals.noise
    if len(noise.q):
        q_j = q_j + noise.q[j]
    if len(noise.v):
        v_j = v_j + noise.v[j]
    return q_j, v_j


def reference_run(
    plant: Plant, obstacles: Sequence[MovingSphere], k1: float, k2: float, *,
    filter_on: bool = True,
) -> Trace:  # fmt: skip
    """Simulate one run from q0 at rest: every step of the module docstring, in order.

    Args:
        plant: The scenario's constants.
        obstacles: The run's obstacles, obstacle 0 of its r_o
            (:meth:`~cbfsweep.core.simulate.Simulator.obstacles`).
        k1: κ1, the gain on h [1/s²]. k2: κ2, on ḣ [1/s].
        filter_on: False: the nominal run (τ_qp = 0 at every step, no QP).

    Returns:
        The run's :class:`Trace`: every step's values, ``done`` < ``steps`` when a logged
        state was not finite (Euler path).
    """
    model, nv, steps, dt = plant.model, plant.nv, plant.steps, plant.dt
    data, true_data = model.createData(), model.createData()
    r_m2, r_sum = plant.pair_radii(obstacles)
    centres = obstacle_centres(obstacles, np.arange(steps + 1, dtype=float) * dt)
    velocities = np.array([o.velocity for o in obstacles], dtype=float)
    signals = plant.signals
    seen = centres if signals is None else centres + signals.centre_error
    period = 1 if signals is None else signals.period
    integral = np.zeros(nv)
    log = _Log(steps, nv, len(r_m2))
    q, v = plant.q0.copy(), np.zeros(nv)
    true_plant = plant.true_plant
    plant_data = true_plant.model.createData() if true_plant is not None else None
    for k in range(steps):
        if k % period == 0:
            q_c, v_c = measured(plant, log, k, q, v)
            a_ref = plant.feedforward[k] - (plant.kd * v_c + plant.kp * q_c)
            if signals is not None and signals.ki > 0.0:
                a_ref = a_ref + signals.ki * integral
                integral = integral + (signals.q_d[k] - q_c) * (period * dt)
            c = control(
                plant, data, k, q_c, v_c, a_ref, (seen[k], velocities), r_m2, (k1, k2), filter_on
            )
        p, dd = c.p, c.dd
        if signals is not None and signals.apart:
            p, dd = _true_distances(plant, true_data, q, centres[k])
        log.q[k], log.v[k], log.a_ref[k], log.p[k], log.h_min[k] = q, v, c.a_ref, p[0], c.h_min
        log.tau_qp[k], log.tau[k], log.gravity[k] = c.tau_qp, c.tau, c.gravity
        log.status[k] = c.status
        log.clear(np.sqrt(dd) - r_sum)
        if not plant.rk4 and k % plant.log_every == 0 and not _finite(q, v):
            log.p[k + 1] = np.nan
            return log.trace(k + 1, False, q, v)
        tau = c.tau  # the plant feels τ + n_τ[k]
        if signals is not None and len(signals.noise.torque):
            tau = c.tau + signals.noise.torque[k]
        q, v = _advance(plant, (data, plant_data), q, v, tau, c.qdd)
    return _finish(plant, data, log, centres[steps], r_sum, q, v)


def _advance(
    plant: Plant, datas: tuple[pin.Data, pin.Data | None], q: Array, v: Array, tau: Array,
    qdd: Array,
) -> tuple[Array, Array]:  # fmt: skip
    """The plant's state after one step [rad, rad/s], (nv,) each, from (q, v) with τ [N·m]
    held: RK4 of ABA, or semi-implicit Euler of the plant's own q̈ (:func:`true_acceleration`)
    or of ``qdd`` = a_ref − M⁻¹ τ_qp when the plant is the model; ``datas``: the model's and
    the true plant's data."""
    true_plant, dt = plant.true_plant, plant.dt
    data, plant_data = datas
    if true_plant is not None and plant_data is not None:
        if plant.rk4:
            return rk4_step(true_plant.model, plant_data, q, v, tau, dt, true_plant)
        qdd = true_acceleration(true_plant, plant_data, q, v, tau, dt)
    elif plant.rk4:
        return rk4_step(plant.model, data, q, v, tau, dt)
    v = v + qdd * dt
    return q + v * dt, v


def _true_distances(plant: Plant, data: pin.Data, q: Array, centres: Array) -> tuple[Array, Array]:
    """The body spheres' centres at the plant's q [m], (bodies, 3), and |p_i − c_j|² of every
    pair with the true obstacles' centres c_j [m], (obstacles, 3) (pair k = j·bodies + i)."""
    pin.framesForwardKinematics(plant.model, data, q)
    p = np.array([data.oMf[f].translation for f in plant.frame_ids])
    d = p[None, :, :] - centres[:, None, :]
    sq = d * d
    return p, (sq[..., 0] + sq[..., 1] + sq[..., 2]).reshape(-1)


def _finish(
    plant: Plant, data: pin.Data, log: _Log, centres: Array, r_sum: Array, q: Array, v: Array
) -> Trace:
    """The trace of a run that did every step: the end-effector sphere after the last step and
    the clearances there, if that state (q [rad], v [rad/s], (nv,)) is finite; centres: the
    obstacles' centres then [m], (obstacles, 3); r_sum: r_i + r_j of each pair [m]."""
    steps = plant.steps
    finite = _finite(q, v)
    if finite:
        pin.framesForwardKinematics(plant.model, data, q)
        last = np.array([data.oMf[f].translation for f in plant.frame_ids])
        log.p[steps] = last[0]
        d = last[None, :, :] - centres[:, None, :]
        log.clear(np.sqrt((d * d).sum(axis=2)).reshape(-1) - r_sum)
    else:
        log.p[steps] = np.nan
    return log.trace(steps, finite, q, v)


def _finite(q: Array, v: Array) -> bool:
    """Every entry of the state (q [rad], v [rad/s], (nv,)) is finite."""
    return bool(np.isfinite(q).all() and np.isfinite(v).all())
