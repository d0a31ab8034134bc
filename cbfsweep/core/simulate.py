"""One scenario's simulator: its robot, reference, obstacles and bodies; runs and their metrics.

The step's formulas are in :mod:`cbfsweep.core.controller`, :mod:`cbfsweep.core.barriers`
and :mod:`cbfsweep.core.cbf`. :class:`Simulator` holds everything that does not depend on
(r_o, κ1, κ2) and simulates each run on one of two engines (:attr:`Simulator.engine`): the
compiled kernel (:func:`cbfsweep.core.compiled.simulate_compiled`, one numba call per run)
wherever it covers the scenario, else the Pinocchio loop,
:func:`cbfsweep.core.reference.reference_run`, which is also the reference the tests hold the
kernel to; then it computes each run's metrics and logged trajectory.

A run's inputs are checked once, where they enter: its numbers by
:class:`~cbfsweep.core.config.RunSpec`, its start pose against its obstacles by
:meth:`Simulator.check` (in :meth:`Simulator.run_batch`, or once per radius by a sweep's plan,
whose runs :meth:`Simulator.run_planned` then trusts). A run's obstacles are built once, with
its r_o (:meth:`Simulator.obstacles`), and go to the engine, the metrics and the mesh clearance.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Sequence
from functools import cached_property

import numpy as np
import numpy.typing as npt

from ..exceptions import ConfigError, ScenarioError, SolverError
from .barriers import MovingSphere, SphereBarriers, SphereObstacle, ecbf_constraint
from .bodies import protected_links, robot_name
from .body_frames import UR_WRISTS, body_frames
from .cbf import AUTO, QpStatus, SafetyFilter, locked_indices, resolve_solver
from .compiled import KernelModels, kernel_models, simulate_compiled
from .config import RunSpec, Scenario, run_id
from .controller import computed_torque, reference_acceleration
from .meshes import MeshClearance
from .metrics import ENGINES, KERNEL, REFERENCE, Metrics, RunResult, diverged, trajectory_columns
from .motion import Motion, build_motion
from .reference import Plant, Signals, Trace, TruePlant, reference_run
from .robot import Robot
from .trajectory import control_times

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]


class Simulator:
    """Runs one scenario for any obstacle radius and gains; build once per process.

    Everything that does not depend on (r_o, κ1, κ2) is computed here once: the robot and
    its protected spheres, the locked joints, the reference at every step, its end-effector
    path, and obstacle 0's centre; a run's obstacles are built with its r_o (:meth:`obstacles`).

    Args:
        scenario: The experiment.
        solver: QP path: ``auto``, ``closed-form`` or a qpsolvers backend name.
        robot: A robot already built for this scenario (optional).
        engine: ``kernel`` or ``reference`` to insist on one (:attr:`engine`); None or
            ``auto``: the kernel wherever it covers the scenario.

    Raises:
        ConfigError: ``engine`` is not one of :data:`~cbfsweep.core.metrics.ENGINES`, or the
            plant's friction lists have neither one value nor one per joint.
    """

    def __init__(
        self,
        scenario: Scenario,
        solver: str = AUTO,
        robot: Robot | None = None,
        engine: str | None = None,
    ) -> None:
        if engine is not None and engine not in (AUTO, *ENGINES):
            raise ConfigError(
                f"unknown engine {engine!r} for {{engine}}; use {AUTO}, {', '.join(ENGINES)}",
                field="engine",
                value=engine,
            )
        self.scenario = scenario
        self.robot = robot if robot is not None else Robot(scenario)
        self.solver = resolve_solver(solver, effort_limits=scenario.torque_limits)
        self.locked = self._locked_joints()
        self.bodies = body_frames(self.robot, scenario)
        self._engine_asked = engine
        if not scenario.plant.is_model:  # refused when built, before any run or write
            scenario.plant.friction(self.robot.nv)
            for j, spec in enumerate(scenario.obstacle_specs()[1:], 1):
                assert spec.radius is not None
                scenario.plant.perceived_radius(spec.radius, f"obstacle {j}")
        self.motion: Motion = build_motion(scenario, self.robot)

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
        ref = self.motion.at(control_times(self.scenario))
        return ref.t, ref.q, ref.v, ref.a

    @cached_property
    def desired_path(self) -> Array:
        """p_d at every control step and at T_end [m], shape (steps + 1, 3)."""
        t_all = np.append(self.reference[0], self.scenario.t_end)
        q_all = self.motion.at(t_all).q
        return self.robot.positions(q_all)

    def path_point(self, phase: float) -> Array:
        """The nominal end-effector position at the motion's time ``phase · duration`` (the
        sweep's ``t_move``) [m], shape (3,)."""
        t_c = np.array([self.motion.phase_time(phase)])
        return self.robot.position(self.motion.at(t_c).q[0])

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
                t0 = self.motion.phase_time(spec.phase)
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

    def barriers(
        self, spec: RunSpec, obstacles: Sequence[MovingSphere] | None = None
    ) -> SphereBarriers:
        """The barrier rows of a run: every body sphere against every obstacle (``obstacles``:
        the run's, built with its r_o; None: built here)."""
        return SphereBarriers(
            [body.radius for body in self.bodies],
            self.obstacles(spec.r_o) if obstacles is None else list(obstacles),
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
        ref = self.motion.at(np.array([t]))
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

    def check(self, spec: RunSpec, obstacles: Sequence[MovingSphere] | None = None) -> None:
        """Refuse a run whose start pose is already inside a barrier sphere, or whose
        obstacle 0 the filter would see with a radius ≤ 0 (``obstacle_radius_error``);
        ``obstacles``: the run's, built with its r_o (None: built here).

        Raises:
            ConfigError: The perceived radius of obstacle 0 is not positive.
            ScenarioError: A barrier sphere contains the start pose.
        """
        self.scenario.plant.perceived_radius(spec.r_o, "obstacle 0 (r_o)")
        q0 = self.motion.start
        points = self.robot.frame_positions(q0, [body.frame_id for body in self.bodies])
        zero = [(0.0, 0.0, 0.0)] * len(points)
        barriers = self.barriers(spec, obstacles)
        rows = barriers.rows(0.0, points, zero, zero, zero)
        for k, h0 in enumerate(rows.h):
            if h0 <= 0.0:
                i, j = barriers.pairs[k]
                body = self.bodies[i]
                r_m = math.sqrt(barriers.r_m2[k])
                raise ScenarioError(
                    f"r_o = {spec.r_o} m: obstacle {j} (barrier radius {r_m:.3f} m around "
                    f"body {body.name}) already contains the start pose, "
                    f"{math.sqrt(max(h0 + r_m**2, 0.0)):.3f} m from its centre; use a smaller r_o"
                )

    @cached_property
    def plant(self) -> Plant:
        """What every run of this scenario shares (:class:`~cbfsweep.core.reference.Plant`;
        a run's obstacles come with the run)."""
        sc = self.scenario
        _, q_ref, v_ref, a_d = self.reference
        effort_limit = self.robot.limits.effort if sc.torque_limits else None
        return Plant(
            model=self.robot.model,
            frame_ids=tuple(body.frame_id for body in self.bodies),
            body_radii=tuple(body.radius for body in self.bodies),
            r_pad=sc.r_pad,
            q0=self.motion.start,
            # a_ref = a_d − kd(v − v_d) − kp(q − q_d) = feedforward − (kd v + kp q)
            feedforward=a_d + sc.kd * v_ref + sc.kp * q_ref,
            kp=sc.kp,
            kd=sc.kd,
            dt=sc.dt,
            log_every=sc.log_every,
            rk4=sc.integrator == "rk4",
            qp=SafetyFilter(
                self.robot.nv, self.locked, self.solver, effort_limit, sc.qp_metric
            ),
            true_plant=None if not sc.plant.own_dynamics else TruePlant(
                self.robot.plant_model(sc.plant), *sc.plant.friction(self.robot.nv)
            ),
            signals=self._signals(q_ref),
        )  # fmt: skip

    def _signals(self, q_ref: Array) -> Signals | None:
        """The run's :class:`~cbfsweep.core.reference.Signals` (the noise drawn once per
        scenario: :meth:`~cbfsweep.core.plant.PlantSpec.noise`); None when the controller
        has no integral term and sees the plant's state and the true obstacles."""
        sc, spec = self.scenario, self.scenario.plant
        apart = spec.delays_state or spec.perceives
        if not (apart or sc.ki > 0.0 or spec.torque_noise > 0.0):
            return None
        return Signals(
            ki=sc.ki,
            q_d=q_ref if sc.ki > 0.0 else np.zeros((0, self.robot.nv)),
            delay=spec.delay_steps,
            period=spec.control_period_steps,
            noise=spec.noise(sc.steps, self.robot.nv),
            centre_error=np.asarray(spec.obstacle_centre_error, dtype=float),
            radius_error=spec.obstacle_radius_error,
            apart=apart,
        )

    @cached_property
    def kernel_models(self) -> KernelModels:
        """The robot as the compiled kernel's models, or why the kernel does not cover the
        scenario (:func:`~cbfsweep.core.compiled.kernel_models`)."""
        return kernel_models(self)

    @cached_property
    def engine(self) -> str:
        """What simulates this scenario's runs: ``kernel`` (the compiled run) wherever it covers
        the scenario (the closed-form filter path, a chain of revolute and prismatic joints),
        else ``reference`` (the Pinocchio loop: named QP solvers, ``torque_limits``).

        Raises:
            SolverError: ``engine="kernel"`` was asked for a scenario the kernel does not cover.
        """
        refusal = self.kernel_models.refusal
        if self._engine_asked != REFERENCE and refusal is None:
            return KERNEL
        if self._engine_asked == KERNEL:
            raise SolverError(f"the compiled kernel does not cover this scenario: {refusal}")
        if refusal is not None:
            logger.info("reference engine: %s", refusal)
        return REFERENCE

    def run(self, spec: RunSpec) -> RunResult:
        """Check and simulate one run and compute its metrics (:meth:`run_batch`)."""
        return self.run_batch([spec])[0]

    def run_batch(
        self, specs: Sequence[RunSpec], *, share_nominal: bool | None = None
    ) -> list[RunResult]:
        """Check each run once (:meth:`check`, against the obstacles it then runs with), then
        simulate them as :meth:`run_planned` does, each under its
        :func:`~cbfsweep.core.config.run_id`. ``share_nominal``: accepted and ignored."""
        runs = []
        for spec in specs:
            obstacles = self.obstacles(spec.r_o)
            self.check(spec, obstacles)
            runs.append((run_id(self.scenario, spec, self.solver), spec, obstacles))
        return self._simulate(runs)

    def run_planned(self, items: Sequence[tuple[str, RunSpec]]) -> list[RunResult]:
        """Simulate runs already checked, under the run ids planned for them: the (run id,
        spec) of a sweep's plan, whose radii :func:`~cbfsweep.pipeline.plan.check_specs`
        checked once each. Nothing is checked here; the results are in the order of
        ``items``. On the kernel (:attr:`engine`) each run is one compiled call; on the
        reference engine, :func:`~cbfsweep.core.reference.reference_run`, one run after the
        other. A run's ``wall_time_s`` is the wall time of its own simulation."""
        return self._simulate([(rid, spec, self.obstacles(spec.r_o)) for rid, spec in items])

    def _simulate(self, runs: list[tuple[str, RunSpec, list[MovingSphere]]]) -> list[RunResult]:
        """The results of (run id, spec, obstacles built with its r_o) runs, in order."""
        if self.engine == KERNEL:
            return [simulate_compiled(self, rid, spec, obstacles) for rid, spec, obstacles in runs]
        plant = self.plant
        out: list[RunResult] = []
        for rid, spec, obstacles in runs:
            started = time.perf_counter()
            # a diverging run overflows before its next logged step says so: not a warning
            with np.errstate(over="ignore", invalid="ignore"):
                trace = reference_run(plant, obstacles, spec.k1, spec.k2)
            out.append(self._result(rid, spec, obstacles, trace, time.perf_counter() - started))
        return out

    def _result(
        self, run_id: str, spec: RunSpec, obstacles: Sequence[MovingSphere], trace: Trace,
        wall: float,
    ) -> RunResult:  # fmt: skip
        """Metrics, mesh clearance and the logged trajectory of one finished run, whose
        ``obstacles`` the reference loop simulated."""
        sc = self.scenario
        nv = self.robot.nv
        t_ref = self.reference[0]
        done = trace.done
        metrics = self._metrics(obstacles, trace, wall)
        idx = np.arange(0, done, sc.log_every)
        if not metrics.diverged:  # every step's state, not only the logged ones
            metrics = dataclasses.replace(
                metrics,
                min_clearance_mesh=self.mesh_clearance(trace.q, t_ref[:done], obstacles),
            )
        trajectory = np.column_stack([
            t_ref[idx], trace.q[idx], trace.v[idx], trace.tau[idx], trace.tau_qp[idx],
            trace.p[idx], self.desired_path[idx], trace.h_min[idx],
        ])  # fmt: skip
        return RunResult(
            run_id=run_id, spec=spec, solver=self.solver, metrics=metrics,
            trajectory=trajectory, columns=trajectory_columns(nv),
        )  # fmt: skip

    @cached_property
    def _meshes(self) -> MeshClearance | None:
        """The collision meshes of the robot's protected links (None without a builtin model)."""
        name = self.scenario.robot or robot_name(self.robot.urdf_path)
        if name is None:
            return None
        return MeshClearance(self.robot.model, self.robot.urdf_path, protected_links(name))

    def mesh_clearance(self, qs: Array, t: Array, obstacles: Sequence[MovingSphere]) -> float:
        """min over the states ``qs`` (shape (n, nv), at times ``t`` [s], in time order) of
        the signed distance from the protected links' collision meshes to every obstacle [m];
        NaN for a robot without a builtin model (:mod:`cbfsweep.core.meshes`, exact branch
        and bound, :meth:`~cbfsweep.core.meshes.MeshClearance.min_clearance_path`)."""
        meshes = self._meshes
        if meshes is None or len(qs) == 0:
            return math.nan
        centres = np.stack([o.centres(t) for o in obstacles], axis=1)
        radii = np.array([o.radius for o in obstacles])
        return meshes.min_clearance_path(qs, centres, radii).distance

    def _metrics(self, obstacles: Sequence[MovingSphere], trace: Trace, wall: float) -> Metrics:
        sc = self.scenario
        dt = sc.dt
        steps, finite = trace.done, trace.finite
        P, TAU, GRAV, STATUS = trace.p, trace.tau, trace.gravity, trace.status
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
        pairs = trace.clearance
        if np.isnan(pairs).all() or not np.isfinite(np.nanmin(pairs)):
            arm_clearance, closest_body, closest_obstacle = math.nan, 0, 0
        else:
            k = int(np.nanargmin(pairs))
            arm_clearance = float(pairs[k])
            closest_body, closest_obstacle = k % len(self.bodies), k // len(self.bodies)
        failures = np.flatnonzero(STATUS == QpStatus.FAILED)
        limits = self.robot.limits
        collided = bool(min_clearance < 0.0)
        reached = bool(end_error <= sc.reach_tol)
        H = trace.h_min
        max_velocity_ratio = float(np.nanmax(np.abs(trace.v) / limits.velocity))
        blew_up = diverged(finite, max_velocity_ratio)
        return Metrics(
            min_clearance=min_clearance,
            collided=collided,
            min_h=float(np.nanmin(H)) if len(H) else math.nan,
            end_error=end_error,
            reached=reached,
            finite=finite,
            good_run=bool(not blew_up and reached and not collided),
            ctrl_effort=float(np.abs(TAU).sum() * dt),
            ctrl_effort_dyn=float(np.abs(TAU - GRAV).sum() * dt),
            track_sep=float(sep.sum() * dt),
            qp_active_fraction=float(np.mean(STATUS == QpStatus.ACTIVE)) if steps else 0.0,
            qp_failures=len(failures),
            qp_first_failure_t=float(failures[0] * dt) if len(failures) else math.nan,
            max_velocity_ratio=max_velocity_ratio,
            max_effort_ratio=float(np.nanmax(np.abs(TAU) / limits.effort)),
            steps=steps,
            wall_time_s=wall,
            min_clearance_arm=arm_clearance,
            collided_arm=bool(arm_clearance < 0.0),
            closest_body=self.bodies[closest_body].name,
            closest_obstacle=closest_obstacle,
        )


def simulate(
    scenario: Scenario,
    spec: RunSpec,
    solver: str = AUTO,
    robot: Robot | None = None,
    engine: str | None = None,
) -> RunResult:
    """Convenience: build a :class:`Simulator`, check ``spec`` and run it once."""
    return Simulator(scenario, solver, robot, engine).run(spec)
