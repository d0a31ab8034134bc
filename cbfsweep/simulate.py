"""One run: the control loop of the ECBF-filtered computed-torque UR10, and its metrics.

Each control step k (t_k = k·dt) does, with the torque held over the step (zero-order hold):

1. Pinocchio: M(q), C(q, q̇)q̇ + G(q), G(q), joint Jacobians and the drift J̇q̇ of the
   end-effector point, all in one ``computeAllTerms`` pass (a = 0), then M⁻¹.
2. Computed torque τ_nom = M a_ref + C q̇ + G (:mod:`cbfsweep.controller`).
3. The ECBF row A τ_qp ≤ b (:mod:`cbfsweep.barriers`) and its QP (:mod:`cbfsweep.cbf`).
4. Plant: a = M⁻¹(τ − C q̇ − G) with τ = τ_nom − τ_qp, then semi-implicit Euler
   (v += a dt, q += v dt) or RK4 with the articulated-body algorithm at each stage.

The loop fuses these calls for speed; the readable formulas live in the modules named.
"""

from __future__ import annotations

import logging
import math
import time
from functools import cached_property

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from .barriers import SphereObstacle, ecbf_constraint
from .cbf import (
    AUTO,
    CLOSED_FORM,
    INFEASIBLE_NORM2,
    QpStatus,
    SafetyFilter,
    locked_joints,
    resolve_solver,
)
from .config import RunSpec, Scenario, run_id
from .controller import computed_torque, reference_acceleration
from .exceptions import ScenarioError
from .metrics import TRAJECTORY_COLUMNS as TRAJECTORY_COLUMNS  # re-exported for callers
from .metrics import Metrics, RunResult, trajectory_columns
from .robot import Robot
from .trajectory import control_times, desired_joint_motion

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]


class Simulator:
    """Runs one scenario for any obstacle radius and gains; build once per process.

    Everything that does not depend on (r_o, κ1, κ2) is computed here once: the robot,
    the reference at every step, its end-effector path, and the obstacle centre.

    Args:
        scenario: The experiment.
        solver: QP path: ``auto``, ``closed-form`` or a qpsolvers backend name.
        robot: A robot already built for this scenario (optional).
    """

    def __init__(self, scenario: Scenario, solver: str = AUTO, robot: Robot | None = None) -> None:
        self.scenario = scenario
        self.robot = robot if robot is not None else Robot(scenario)
        self.solver = resolve_solver(solver, effort_limits=scenario.torque_limits)
        self.locked = locked_joints(self.robot.nv, scenario.wrist_lock)
        if scenario.wrist_lock and self.robot.nv < 4:
            raise ScenarioError("wrist_lock needs at least 4 joints")

    @cached_property
    def reference(self) -> tuple[Array, Array, Array, Array]:
        """(t, q_d, v_d, a_d) at every control step, plus the end point at T_end."""
        ref = desired_joint_motion(self.scenario, control_times(self.scenario))
        return ref.t, ref.q, ref.v, ref.a

    @cached_property
    def desired_path(self) -> Array:
        """p_d at every control step and at T_end [m], shape (steps + 1, 3)."""
        t_all = np.append(self.reference[0], self.scenario.t_end)
        q_all = desired_joint_motion(self.scenario, t_all).q
        return self.robot.positions(q_all)

    @cached_property
    def obstacle_centre(self) -> Array:
        """Obstacle centre: p_d at ``obstacle_phase · t_move`` plus ``obstacle_offset`` [m]."""
        t_c = np.array([self.scenario.obstacle_phase * self.scenario.t_move])
        on_path = self.robot.position(desired_joint_motion(self.scenario, t_c).q[0])
        return on_path + np.asarray(self.scenario.obstacle_offset)

    def obstacle(self, r_o: float) -> SphereObstacle:
        """The obstacle of radius r_o [m] at :attr:`obstacle_centre`."""
        return SphereObstacle(
            centre=self.obstacle_centre,
            r_o=r_o,
            r_ee=self.scenario.r_ee,
            r_pad=self.scenario.r_pad,
        )

    def control_terms(
        self, t: float, q: Array, v: Array, spec: RunSpec
    ) -> tuple[Array, Array, float, float]:
        """The readable (unfused) version of one step's control: (τ_nom, A, b, h).

        Built from :mod:`cbfsweep.controller` and :mod:`cbfsweep.barriers`; the hot loop of
        :meth:`run` computes the same quantities in fused form, and the tests hold the two
        equal.
        """
        ref = desired_joint_motion(self.scenario, np.array([t]))
        robot = self.robot
        a_ref = reference_acceleration(
            q, v, ref.q[0], ref.v[0], ref.a[0], self.scenario.kp, self.scenario.kd
        )
        tau_nom = computed_torque(robot.mass_matrix(q), robot.nonlinear_effects(q, v), a_ref)
        J = robot.jacobian(q)
        obstacle = self.obstacle(spec.r_o)
        A, b, h = ecbf_constraint(
            robot.position(q),
            J @ v,
            J @ a_ref + robot.jdot_v(q, v),
            J,
            np.asarray(np.linalg.inv(robot.mass_matrix(q)), dtype=float),
            obstacle.centre,
            obstacle.r_m,
            spec.k1,
            spec.k2,
        )
        return tau_nom, A, b, h

    def check(self, spec: RunSpec) -> None:
        """Refuse a run whose start pose is already inside the barrier sphere."""
        obstacle = self.obstacle(spec.r_o)
        h0 = obstacle.barrier(self.desired_path[0])
        if h0 <= 0.0:
            raise ScenarioError(
                f"r_o = {spec.r_o} m: the obstacle (barrier radius {obstacle.r_m:.3f} m) already "
                f"contains the start pose, {math.sqrt(max(h0 + obstacle.r_m**2, 0.0)):.3f} m "
                "from its centre; use a smaller r_o"
            )

    def run(self, spec: RunSpec) -> RunResult:
        """Simulate one run and compute its metrics.

        Each step k computes, in fused form (the readable versions are in the modules named
        and in :meth:`control_terms`; a test holds the two equal):

            a_ref = q̈_d − K_d(q̇ − q̇_d) − K_p(q − q_d) = f_k − (K_d q̇ + K_p q)   (controller)
            τ_nom = M a_ref + C q̇ + G                                           (controller)
            d = p − p_o,  h = |d|² − r_m²,  ḣ = 2 dᵀ J q̇                         (barriers)
            ḧ_nom = 2|J q̇|² + 2 dᵀ(J a_ref + J̇ q̇),  b = ḧ_nom + κ2 ḣ + κ1 h
            A = 2 dᵀ J M⁻¹;  τ_qp = A_f b / |A_f|² on the free joints f if b < 0, else 0  (cbf)
            τ = τ_nom − τ_qp,   a = M⁻¹(τ − C q̇ − G)                    (plant, applied τ)
            q̇ ← q̇ + a dt,  q ← q + q̇ dt                            (semi-implicit Euler)

        with f_k = q̈_d + K_d q̇_d + K_p q_d precomputed for every step. For speed the loop
        keeps 3-vectors as Python floats, reads M, C q̇ + G, G, M⁻¹ and p through live views
        of Pinocchio's data (:func:`_live_views`), multiplies arrays by arrays rather than by
        Python floats, and stores only what the metrics and the trajectory need;
        docs/performance.md gives what each of these buys.
        """
        self.check(spec)
        started = time.perf_counter()
        sc = self.scenario
        model, frame_id = self.robot.model, self.robot.frame_id
        data = model.createData()
        nv = self.robot.nv
        t_ref, q_ref, v_ref, a_ref_d = self.reference
        steps, dt = sc.steps, sc.dt
        kp, kd = sc.kp, sc.kd
        k1, k2 = spec.k1, spec.k2
        obstacle = self.obstacle(spec.r_o)
        centre, r_m = obstacle.centre, obstacle.r_m
        effort_limit = self.robot.limits.effort if sc.torque_limits else None
        qp = SafetyFilter(nv, self.locked, self.solver, effort_limit)
        rk4 = sc.integrator == "rk4"
        log_every = sc.log_every
        world = pin.LOCAL_WORLD_ALIGNED
        all_terms = pin.computeAllTerms
        frame_placement = pin.updateFramePlacement
        frame_jacobian = pin.getFrameJacobian
        frame_drift = pin.getFrameClassicalAcceleration
        inverse_inertia = pin.computeMinverse
        M, nle, grav, M_inv, p = _live_views(data, frame_id)
        M_dot, M_inv_dot = M.dot, M_inv.dot

        # a_ref = a_d − kd(v − v_d) − kp(q − q_d) = feedforward − (kd v + kp q)
        feedforward = a_ref_d + kd * v_ref + kp * q_ref
        # array × array is about twice as fast as array × Python float here
        kp_, kd_, dt_ = np.full(nv, kp), np.full(nv, kd), np.full(nv, dt)
        c_x, c_y, c_z = (float(x) for x in centre)
        r_m2 = r_m * r_m
        n_free = len(qp.free)
        # Inline closed form when the free joints come first (the wrist lock); else qp.solve.
        closed_form = qp.solver == CLOSED_FORM and bool(np.array_equal(qp.free, np.arange(n_free)))
        M_inv_free = M_inv[:, :n_free]  # a live view too
        P = np.empty((steps + 1, 3))
        V = np.empty((steps, nv))
        Q = np.empty((steps, nv))
        TAU = np.empty((steps, nv))
        TAU_QP = np.zeros((steps, nv))
        TAU_QP_free = TAU_QP[:, :n_free]
        GRAV = np.empty((steps, nv))
        H = np.empty(steps)
        STATUS = np.zeros(steps, dtype=np.int8)
        finite = True
        done = steps
        active, failed = QpStatus.ACTIVE, QpStatus.FAILED

        q = np.array(sc.q0, dtype=float)
        v = np.zeros(nv)
        for k in range(steps):
            all_terms(model, data, q, v)
            frame_placement(model, data, frame_id)
            J3 = frame_jacobian(model, data, frame_id, world)[:3]
            drift = frame_drift(model, data, frame_id, world).linear
            if not rk4:  # the Euler plant needs M⁻¹ at every step, RK4 (ABA) only for the QP
                inverse_inertia(model, data, q)

            a_ref = feedforward[k] - (kd_ * v + kp_ * q)
            tau = M_dot(a_ref) + nle
            p_x, p_y, p_z = p.tolist()
            d_x, d_y, d_z = p_x - c_x, p_y - c_y, p_z - c_z
            pv_x, pv_y, pv_z = J3.dot(v).tolist()
            pa_x, pa_y, pa_z = J3.dot(a_ref).tolist()
            dr_x, dr_y, dr_z = drift.tolist()
            h = d_x * d_x + d_y * d_y + d_z * d_z - r_m2
            h_dot = 2.0 * (d_x * pv_x + d_y * pv_y + d_z * pv_z)
            h_ddot = 2.0 * (
                pv_x * pv_x
                + pv_y * pv_y
                + pv_z * pv_z
                + d_x * (pa_x + dr_x)
                + d_y * (pa_y + dr_y)
                + d_z * (pa_z + dr_z)
            )
            b = h_ddot + k2 * h_dot + k1 * h
            if not b >= 0.0 or not closed_form:  # a NaN b goes on, and fails
                if rk4:
                    inverse_inertia(model, data, q)
                SJ = np.array([2.0 * d_x, 2.0 * d_y, 2.0 * d_z]).dot(J3)
                if closed_form:
                    A_free = SJ.dot(M_inv_free)
                    norm2 = A_free.dot(A_free)
                    if norm2 > INFEASIBLE_NORM2:
                        tau_qp_free = A_free * (b / norm2)
                        tau[:n_free] -= tau_qp_free
                        TAU_QP_free[k] = tau_qp_free
                        STATUS[k] = active
                    else:
                        STATUS[k] = failed
                else:
                    tau_qp, status = qp.solve(SJ.dot(M_inv), b, tau)
                    if status == active:
                        tau = tau - tau_qp
                        TAU_QP[k] = tau_qp
                    STATUS[k] = status

            P[k] = p
            V[k] = v
            TAU[k] = tau
            GRAV[k] = grav
            H[k] = h

            if k % log_every == 0:
                Q[k] = q
                if not rk4 and not (np.isfinite(q).all() and np.isfinite(v).all()):
                    finite = False
                    done = k + 1
                    break
            if rk4:
                q, v = _rk4_step(model, data, q, v, tau, dt)
            else:
                v = v + M_inv_dot(tau - nle) * dt_
                q = q + v * dt_
        if finite and not (np.isfinite(q).all() and np.isfinite(v).all()):
            finite = False

        if finite:
            pin.framesForwardKinematics(model, data, q)
            P[steps] = data.oMf[frame_id].translation
        else:
            P[done] = np.nan
        wall = time.perf_counter() - started
        metrics = self._metrics(
            obstacle,
            P[: done + 1],
            V[:done],
            TAU[:done],
            GRAV[:done],
            H[:done],
            STATUS[:done],
            finite,
            done,
            wall,
        )
        idx = np.arange(0, done, log_every)
        trajectory = np.column_stack(
            [
                t_ref[idx],
                Q[idx],
                V[idx],
                TAU[idx],
                TAU_QP[idx],
                P[idx],
                self.desired_path[idx],
                H[idx],
            ]
        )
        return RunResult(
            run_id=run_id(sc, spec, self.solver),
            spec=spec,
            solver=self.solver,
            metrics=metrics,
            trajectory=trajectory,
            columns=trajectory_columns(nv),
        )

    def _metrics(
        self,
        obstacle: SphereObstacle,
        P: Array,
        V: Array,
        TAU: Array,
        GRAV: Array,
        H: Array,
        STATUS: npt.NDArray[np.int8],
        finite: bool,
        steps: int,
        wall: float,
    ) -> Metrics:
        sc = self.scenario
        dt = sc.dt
        with np.errstate(invalid="ignore"):
            dist = np.linalg.norm(P - obstacle.centre, axis=1)
            min_clearance = float(np.nanmin(dist) - obstacle.r_o - obstacle.r_ee)
            p_d = self.desired_path[: len(P)]
            sep = np.linalg.norm(P[:steps] - p_d[:steps], axis=1)
            end_error = float(np.linalg.norm(P[-1] - self.desired_path[-1])) if finite else math.inf
        failures = np.flatnonzero(STATUS == QpStatus.FAILED)
        limits = self.robot.limits
        collided = bool(min_clearance < 0.0)
        reached = bool(end_error <= sc.reach_tol)
        return Metrics(
            min_clearance=min_clearance,
            collided=collided,
            min_h=float(np.nanmin(H)) if len(H) else math.nan,
            end_error=end_error,
            reached=reached,
            finite=finite,
            good_run=bool(finite and reached and not collided),
            ctrl_effort=float(np.abs(TAU).sum() * dt),
            ctrl_effort_dyn=float(np.abs(TAU - GRAV).sum() * dt),
            track_sep=float(sep.sum() * dt),
            qp_active_fraction=float(np.mean(STATUS == QpStatus.ACTIVE)) if steps else 0.0,
            qp_failures=len(failures),
            qp_first_failure_t=float(failures[0] * dt) if len(failures) else math.nan,
            max_velocity_ratio=float(np.nanmax(np.abs(V) / limits.velocity)),
            max_effort_ratio=float(np.nanmax(np.abs(TAU) / limits.effort)),
            steps=steps,
            wall_time_s=wall,
        )


def _rk4_step(
    model: pin.Model, data: pin.Data, q: Array, v: Array, tau: Array, dt: float
) -> tuple[Array, Array]:
    """One RK4 step of q̈ = ABA(q, q̇, τ) with τ held constant.

        a1 = ABA(q, v),                  (q2, v2) = (q + dt/2 v,  v + dt/2 a1)
        a2 = ABA(q2, v2),                (q3, v3) = (q + dt/2 v2, v + dt/2 a2)
        a3 = ABA(q3, v3),                (q4, v4) = (q + dt v3,   v + dt a3)
        a4 = ABA(q4, v4)
        q ← q + dt/6 (v + 2 v2 + 2 v3 + v4),   v ← v + dt/6 (a1 + 2 a2 + 2 a3 + a4)

    ``aba`` returns a new array, so no copies are needed. Array × array is about twice as
    fast as array × Python float here, and 2x = x + x exactly, hence the forms below.
    """
    aba = pin.aba
    n = len(v)
    half, full, sixth = np.full(n, 0.5 * dt), np.full(n, dt), np.full(n, dt / 6.0)
    a1 = aba(model, data, q, v, tau)
    q2, v2 = q + half * v, v + half * a1
    a2 = aba(model, data, q2, v2, tau)
    q3, v3 = q + half * v2, v + half * a2
    a3 = aba(model, data, q3, v3, tau)
    q4, v4 = q + full * v3, v + full * a3
    a4 = aba(model, data, q4, v4, tau)
    q_next = q + sixth * (v + (v2 + v2) + (v3 + v3) + v4)
    v_next = v + sixth * (a1 + (a2 + a2) + (a3 + a3) + a4)
    return q_next, v_next


def simulate(
    scenario: Scenario, spec: RunSpec, solver: str = AUTO, robot: Robot | None = None
) -> RunResult:
    """Convenience: build a :class:`Simulator` and run ``spec`` once."""
    return Simulator(scenario, solver, robot).run(spec)


def _live_views(data: pin.Data, frame_id: int) -> tuple[Array, Array, Array, Array, Array]:
    """Views of M, C q̇ + G, G, M⁻¹ and the frame position that Pinocchio overwrites in place.

    Taking them once saves creating a new view at every access (about 0.3 µs each). The
    bindings must return views into ``data``, not copies; checked here so that a change in
    Pinocchio cannot silently freeze these values.
    """
    views = (data.M, data.nle, data.g, data.Minv, data.oMf[frame_id].translation)
    again = (data.M, data.nle, data.g, data.Minv, data.oMf[frame_id].translation)
    if not all(np.shares_memory(a, b) for a, b in zip(views, again, strict=True)):
        raise RuntimeError(
            f"pinocchio {pin.__version__} returns copies of data.M/nle/g/Minv/oMf, but the "
            "simulation loop needs views into data (as pin 4.1 returns)"
        )
    return views
