"""One run: the control loop of the ECBF-filtered computed-torque UR10, and its metrics.

Each control step k (t_k = k·dt) does, with the torque held over the step (zero-order hold):

1. Pinocchio: M(q), C(q, q̇)q̇ + G(q), G(q), joint Jacobians and the drift J̇q̇ of the
   end-effector point, all in one ``computeAllTerms`` pass (a = 0), then M⁻¹.
2. Computed torque τ_nom = M a_ref + C q̇ + G (:mod:`cbfsweep.core.controller`).
3. The ECBF row A τ_qp ≤ b (:mod:`cbfsweep.core.barriers`) and its QP (:mod:`cbfsweep.core.cbf`).
4. Plant: a = M⁻¹(τ − C q̇ − G) with τ = τ_nom − τ_qp, then semi-implicit Euler
   (v += a dt, q += v dt) or RK4 with the articulated-body algorithm at each stage.

The loop fuses these calls for speed; the readable formulas live in the modules named.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from functools import cached_property

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..exceptions import ScenarioError
from .barriers import MovingSphere, SphereBarriers, SphereObstacle, ecbf_constraint
from .bodies import protected_links, robot_name
from .body_frames import UR_WRISTS, body_frames
from .cbf import (
    AUTO,
    CLOSED_FORM,
    QpStatus,
    SafetyFilter,
    locked_indices,
    resolve_solver,
)
from .config import RunSpec, Scenario, run_id
from .controller import computed_torque, reference_acceleration
from .meshes import MeshClearance
from .metrics import Metrics, RunResult, trajectory_columns
from .robot import Robot
from .trajectory import control_times, desired_joint_motion

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]


class Simulator:
    """Runs one scenario for any obstacle radius and gains; build once per process.

    Everything that does not depend on (r_o, κ1, κ2) is computed here once: the robot and
    its protected spheres, the locked joints, the reference at every step, its end-effector
    path, and the obstacles.

    Args:
        scenario: The experiment.
        solver: QP path: ``auto``, ``closed-form`` or a qpsolvers backend name.
        robot: A robot already built for this scenario (optional).
    """

    def __init__(self, scenario: Scenario, solver: str = AUTO, robot: Robot | None = None) -> None:
        self.scenario = scenario
        self.robot = robot if robot is not None else Robot(scenario)
        self.solver = resolve_solver(solver, effort_limits=scenario.torque_limits)
        self.locked = self._locked_joints()
        self.bodies = body_frames(self.robot, scenario)

    def _locked_joints(self) -> tuple[int, ...]:
        """Velocity indices held at τ_qp = 0: ``locked_joints``, else with ``wrist_lock``
        the three wrists of a UR arm (the paper's constraint) and nothing on other arms."""
        sc, robot = self.scenario, self.robot
        names = robot.joint_names
        if sc.locked_joints is not None:
            return locked_indices(names, sc.locked_joints)
        if not sc.wrist_lock:
            return ()
        if all(w in names for w in UR_WRISTS):
            return locked_indices(names, UR_WRISTS)
        return ()  # other arms lock nothing unless locked_joints names the joints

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

    def path_point(self, phase: float) -> Array:
        """The nominal end-effector position at ``phase · t_move`` [m], shape (3,)."""
        t_c = np.array([phase * self.scenario.t_move])
        return self.robot.position(desired_joint_motion(self.scenario, t_c).q[0])

    @cached_property
    def obstacle_centre(self) -> Array:
        """Obstacle 0's centre (at its reference time) [m], shape (3,)."""
        spec = self.scenario.obstacle_specs()[0]
        if spec.centre is not None:
            return np.asarray(spec.centre, dtype=float)
        assert spec.phase is not None
        return self.path_point(spec.phase) + np.asarray(spec.offset)

    def obstacles(self, r_o: float) -> list[MovingSphere]:
        """Every obstacle of a run with obstacle 0 of radius r_o [m]."""
        out = []
        for j, spec in enumerate(self.scenario.obstacle_specs()):
            if spec.centre is not None:
                centre, t0 = np.asarray(spec.centre, dtype=float), 0.0
            else:
                assert spec.phase is not None
                t0 = spec.phase * self.scenario.t_move
                centre = self.obstacle_centre if j == 0 else self.path_point(spec.phase)
                if j != 0:
                    centre = centre + np.asarray(spec.offset)
            radius = r_o if j == 0 else spec.radius
            assert radius is not None
            x, y, z = (float(c) for c in centre)
            out.append(MovingSphere((x, y, z), float(radius), spec.velocity, t0))
        return out

    def obstacle(self, r_o: float) -> SphereObstacle:
        """Obstacle 0 of radius r_o [m] at :attr:`obstacle_centre`, with the end-effector
        sphere's clearance radii (for figures and the paper's single barrier)."""
        return SphereObstacle(
            centre=self.obstacle_centre,
            r_o=r_o,
            r_ee=self.scenario.r_ee,
            r_pad=self.scenario.r_pad,
        )

    def barriers(self, spec: RunSpec) -> SphereBarriers:
        """The barrier rows of a run: every body sphere against every obstacle."""
        return SphereBarriers(
            [body.radius for body in self.bodies],
            self.obstacles(spec.r_o),
            self.scenario.r_pad,
            spec.k1,
            spec.k2,
        )

    def control_terms(
        self, t: float, q: Array, v: Array, spec: RunSpec
    ) -> tuple[Array, Array, float, float]:
        """One step's control from the textbook formulas (unfused): (τ_nom, A, b, h) of the
        paper's single end-effector row, from :mod:`cbfsweep.core.controller` and
        :func:`cbfsweep.core.barriers.ecbf_constraint`; the tests hold :meth:`run` to it."""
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
        """Refuse a run whose start pose is already inside a barrier sphere."""
        q0 = np.asarray(self.scenario.q0, dtype=float)
        points = self.robot.frame_positions(q0, [body.frame_id for body in self.bodies])
        zero = [(0.0, 0.0, 0.0)] * len(points)
        rows = self.barriers(spec).rows(0.0, points, zero, zero, zero)
        for k, h0 in enumerate(rows.h):
            if h0 <= 0.0:
                i, j = self.barriers(spec).pairs[k]
                body = self.bodies[i]
                r_m = math.sqrt(self.barriers(spec).r_m2[k])
                raise ScenarioError(
                    f"r_o = {spec.r_o} m: obstacle {j} (barrier radius {r_m:.3f} m around "
                    f"body {body.name}) already contains the start pose, "
                    f"{math.sqrt(max(h0 + r_m**2, 0.0)):.3f} m from its centre; use a smaller r_o"
                )

    def run(self, spec: RunSpec) -> RunResult:
        """Simulate one run and compute its metrics.

        Each control step k (t_k = k·dt) does, with the torque held over the step:

            a_ref = q̈_d − K_d(q̇ − q̇_d) − K_p(q − q_d) = f_k − (K_d q̇ + K_p q)   (controller)
            τ_nom = M a_ref + C q̇ + G                                           (controller)
            rows (h, ḣ, b) of every body–obstacle pair     (barriers.SphereBarriers.rows)
            τ_qp = 0 if every b ≥ 0, else the QP        (cbf.SafetyFilter.solve_rows)
            τ = τ_nom − τ_qp,   a = M⁻¹(τ − C q̇ − G)                    (plant, applied τ)
            q̇ ← q̇ + a dt,  q ← q + q̇ dt                            (semi-implicit Euler)

        with f_k = q̈_d + K_d q̇_d + K_p q_d precomputed for every step. Pinocchio gives M,
        C q̇ + G, G, M⁻¹ (one ``computeAllTerms`` pass with a = 0, then ``computeMinverse``) and
        each body sphere's position, Jacobian and drift J̇ q̇. For speed the loop reads those
        through live views of Pinocchio's data (:func:`_live_views`), multiplies arrays by
        arrays rather than by Python floats, and stores only what the metrics and the
        trajectory need; docs/performance.md gives what each of these buys.
        """
        self.check(spec)
        started = time.perf_counter()
        sc = self.scenario
        model = self.robot.model
        data = model.createData()
        nv = self.robot.nv
        t_ref, q_ref, v_ref, a_ref_d = self.reference
        steps, dt = sc.steps, sc.dt
        kp, kd = sc.kp, sc.kd
        barriers = self.barriers(spec)
        obstacles = barriers.obstacles
        effort_limit = self.robot.limits.effort if sc.torque_limits else None
        qp = SafetyFilter(nv, self.locked, self.solver, effort_limit)
        skip_when_safe = qp.solver == CLOSED_FORM
        rk4 = sc.integrator == "rk4"
        log_every = sc.log_every
        world = pin.LOCAL_WORLD_ALIGNED
        all_terms = pin.computeAllTerms
        frame_placement = pin.updateFramePlacement
        frame_jacobian = pin.getFrameJacobian
        frame_drift = pin.getFrameClassicalAcceleration
        inverse_inertia = pin.computeMinverse
        frame_ids = [body.frame_id for body in self.bodies]
        M, nle, grav, M_inv, positions = _live_views(data, frame_ids)
        M_dot, M_inv_dot = M.dot, M_inv.dot
        ee = 0  # body_frames puts the end-effector sphere first

        # a_ref = a_d − kd(v − v_d) − kp(q − q_d) = feedforward − (kd v + kp q)
        feedforward = a_ref_d + kd * v_ref + kp * q_ref
        # array × array is about twice as fast as array × Python float here
        kp_, kd_, dt_ = np.full(nv, kp), np.full(nv, kd), np.full(nv, dt)
        P = np.empty((steps + 1, 3))
        V = np.empty((steps, nv))
        Q = np.empty((steps, nv))
        TAU = np.empty((steps, nv))
        TAU_QP = np.zeros((steps, nv))
        GRAV = np.empty((steps, nv))
        H = np.empty(steps)
        STATUS = np.zeros(steps, dtype=np.int8)
        bodies_log = np.empty((steps + 1, len(frame_ids), 3)) if len(frame_ids) > 1 else None
        finite = True
        done = steps
        active = QpStatus.ACTIVE

        q = np.array(sc.q0, dtype=float)
        v = np.zeros(nv)
        for k in range(steps):
            all_terms(model, data, q, v)
            if not rk4:  # the Euler plant needs M⁻¹ at every step, RK4 (ABA) only for the QP
                inverse_inertia(model, data, q)
            a_ref = feedforward[k] - (kd_ * v + kp_ * q)
            tau = M_dot(a_ref) + nle
            J, p_dot, p_acc, drift = [], [], [], []
            for frame_id in frame_ids:
                frame_placement(model, data, frame_id)
                J_i = frame_jacobian(model, data, frame_id, world)[:3]
                J.append(J_i)
                p_dot.append(J_i.dot(v).tolist())
                p_acc.append(J_i.dot(a_ref).tolist())
                drift.append(frame_drift(model, data, frame_id, world).linear.tolist())
            points = [p.tolist() for p in positions]
            rows = barriers.rows(t_ref[k], points, p_dot, p_acc, drift)
            if not rows.safe or not skip_when_safe:  # a NaN b is not safe: it goes on, fails
                if rk4:
                    inverse_inertia(model, data, q)
                A = barriers.constraint_matrix(rows, J, M_inv)
                tau_qp, status = qp.solve_rows(A, np.array(rows.b), tau)
                if status == active:
                    tau = tau - tau_qp
                    TAU_QP[k] = tau_qp
                STATUS[k] = status

            P[k] = positions[ee]
            if bodies_log is not None:
                bodies_log[k] = points
            V[k] = v
            TAU[k] = tau
            GRAV[k] = grav
            H[k] = rows.h_min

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
            P[steps] = data.oMf[frame_ids[ee]].translation
            if bodies_log is not None:
                bodies_log[steps] = [data.oMf[i].translation for i in frame_ids]
        else:
            P[done] = np.nan
            if bodies_log is not None:
                bodies_log[done] = np.nan
        arm = bodies_log[: done + 1] if bodies_log is not None else P[: done + 1, None, :]
        wall = time.perf_counter() - started
        metrics = self._metrics(
            obstacles,
            arm,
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
        if finite:
            metrics = dataclasses.replace(
                metrics, min_clearance_mesh=self.mesh_clearance(Q[idx], t_ref[idx], obstacles)
            )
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

    @cached_property
    def _meshes(self) -> MeshClearance | None:
        """The collision meshes of the robot's protected links (None without a builtin model)."""
        name = self.scenario.robot or robot_name(self.robot.urdf_path)
        if name is None:
            return None
        return MeshClearance(self.robot.model, self.robot.urdf_path, protected_links(name))

    def mesh_clearance(self, qs: Array, t: Array, obstacles: list[MovingSphere]) -> float:
        """min over the samples ``qs`` (shape (n, nv), at times ``t`` [s]) of the signed
        distance from the protected links' collision meshes to every obstacle [m]; NaN for a
        robot without a builtin model (:mod:`cbfsweep.core.meshes`, exact branch and bound)."""
        meshes = self._meshes
        if meshes is None or len(qs) == 0:
            return math.nan
        centres = np.stack([o.centres(t) for o in obstacles], axis=1)
        radii = np.array([o.radius for o in obstacles])
        return meshes.min_clearance(qs, centres, radii).distance

    def _metrics(
        self,
        obstacles: list[MovingSphere],
        arm: Array,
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
        t = np.arange(len(P), dtype=np.float64) * dt
        with np.errstate(invalid="ignore"):
            min_clearance = math.inf
            for obstacle in obstacles:
                centres = obstacle.centres(t) if obstacle.moving else np.asarray(obstacle.centre)
                dist = np.linalg.norm(P - centres, axis=1)
                clearance = float(np.nanmin(dist) - obstacle.radius - sc.r_ee)
                min_clearance = min(min_clearance, clearance)
            p_d = self.desired_path[: len(P)]
            sep = np.linalg.norm(P[:steps] - p_d[:steps], axis=1)
            end_error = float(np.linalg.norm(P[-1] - self.desired_path[-1])) if finite else math.inf
            arm_clearance, closest_body, closest_obstacle = self._arm_clearance(obstacles, arm, t)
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
            min_clearance_arm=arm_clearance,
            collided_arm=bool(arm_clearance < 0.0),
            closest_body=self.bodies[closest_body].name,
            closest_obstacle=closest_obstacle,
        )

    def _arm_clearance(
        self, obstacles: list[MovingSphere], arm: Array, t: Array
    ) -> tuple[float, int, int]:
        """(min_i,j,k |p_i(t_k) − c_j(t_k)| − r_i − r_j, its body i, its obstacle j).

        Args:
            arm: Each body sphere's centre at each step, shape (steps + 1, bodies, 3) [m].
            t: The step times, shape (steps + 1,) [s].
        """
        radii = np.array([body.radius for body in self.bodies])
        best, best_body, best_obstacle = math.inf, 0, 0
        for j, obstacle in enumerate(obstacles):
            centres = obstacle.centres(t[: len(arm)]) if obstacle.moving else obstacle.centre
            gap = np.linalg.norm(arm - np.asarray(centres).reshape(-1, 1, 3), axis=2)
            clearance = gap - obstacle.radius - radii  # as min_clearance: (|d| − r_o) − r_ee
            if np.isnan(clearance).all():
                continue
            k = int(np.nanargmin(clearance))
            value = float(clearance.flat[k])
            if value < best:
                best, best_body, best_obstacle = value, k % len(radii), j
        return best if math.isfinite(best) else math.nan, best_body, best_obstacle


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


def _live_views(
    data: pin.Data, frame_ids: list[int]
) -> tuple[Array, Array, Array, Array, list[Array]]:
    """Views of M, C q̇ + G, G, M⁻¹ and each frame's position that Pinocchio overwrites in place.

    Taking them once saves creating a new view at every access (about 0.3 µs each). The
    bindings must return views into ``data``, not copies; checked here so that a change in
    Pinocchio cannot silently freeze these values.
    """
    views = (data.M, data.nle, data.g, data.Minv)
    again = (data.M, data.nle, data.g, data.Minv)
    positions = [data.oMf[i].translation for i in frame_ids]
    positions_again = [data.oMf[i].translation for i in frame_ids]
    pairs = [*zip(views, again, strict=True), *zip(positions, positions_again, strict=True)]
    if not all(np.shares_memory(a, b) for a, b in pairs):
        raise RuntimeError(
            f"pinocchio {pin.__version__} returns copies of data.M/nle/g/Minv/oMf, but the "
            "simulation loop needs views into data (as pin 4.1 returns)"
        )
    return (*views, positions)
