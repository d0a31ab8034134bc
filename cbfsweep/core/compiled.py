"""A simulator's run on the compiled kernel: its arrays for :func:`~.kernel.run.filtered_run`
and its ``RunResult`` back.

:func:`kernel_models` reads a simulator's robot into the kernel's models once (or says why
the kernel does not cover its scenario: :class:`KernelModels` ``refusal``); :func:`run_inputs`
reads a :class:`~cbfsweep.core.simulate.Simulator` (its plant constants, locked joints, the
filter's metric, desired path and limits) and a run's obstacles, built once with its r_o, into
the run's :class:`~.kernel.run.Scene`, work and output arrays, with the controller's and the
plant's models as two :class:`~.kernel.model.ChainModel` values; :func:`simulate_compiled`
runs it and returns what ``Simulator.run`` returns: :func:`run_result` turns the accumulators
of :mod:`.kernel.metrics` into the metrics ``Simulator._metrics`` computes from a whole trace,
with the same obstacles. Nothing here checks a run: its caller did (``Simulator.run_batch``, or
the plan of a sweep).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .. import NOTICE_LOGGER
from ..exceptions import ConfigError, SolverError
from .barriers import MovingSphere
from .cbf import CLOSED_FORM
from .config import INERTIA, RunSpec
from .kernel import metrics as m
from .kernel.model import ChainModel, FrameSet, chain_model, frame_set
from .kernel.run import RunOutputs, RunWork, Scene, filtered_run, run_outputs, run_work
from .metrics import KERNEL, Metrics, RunResult, diverged, trajectory_columns

if TYPE_CHECKING:
    from .simulate import Simulator

logger = logging.getLogger(__name__)

#: Cold compilation of :func:`filtered_run` on this kind of machine (2 cores), for the notice.
COMPILE_SECONDS = 60


class KernelModels(NamedTuple):
    """A simulator's robot as the kernel's models (the plant's differs from the controller's
    with a payload or a mass scale), its body frames, or why the kernel does not cover the
    scenario.

    Attributes:
        controller, plant: The controller's and the plant's :class:`ChainModel`.
        frames: The body spheres' frames.
        refusal: Why the reference loop runs instead (None: the kernel covers the scenario).
    """

    controller: ChainModel | None
    plant: ChainModel | None
    frames: FrameSet | None
    refusal: str | None


def kernel_models(simulator: Simulator) -> KernelModels:
    """The kernel's models of ``simulator``'s robot (the plant's from ``[scenario.plant]``:
    ``Robot.plant_model``), or the reason it does not cover the scenario: a named QP solver or
    effort limits (``torque_limits``), or a joint that is not a 1-DoF revolute or prismatic
    joint."""
    qp = simulator.plant.qp
    if qp.solver != CLOSED_FORM:
        return KernelModels(None, None, None, f"solver {qp.solver!r} runs in the reference loop")
    if qp.effort_limit is not None:
        return KernelModels(None, None, None, "torque_limits run in the reference loop")
    model, spec = simulator.plant.model, simulator.scenario.plant
    try:
        controller = chain_model(model)
        plant = chain_model(simulator.robot.plant_model(spec) if spec.changes_inertia else model)
    except ConfigError as exc:
        return KernelModels(None, None, None, str(exc))
    return KernelModels(controller, plant, frame_set(model, list(simulator.plant.frame_ids)), None)


_notices = logging.getLogger(NOTICE_LOGGER)
_loaded = False


def is_cached() -> bool:
    """Whether numba's cache holds :func:`filtered_run` (its index file exists; the kernel's
    entry points share one signature for every scenario). False if that cannot be told."""
    try:
        return Path(filtered_run._cache._cache_file._index_path).exists()
    except AttributeError:  # another numba's internals: no notice rather than a wrong one
        return True


def load_kernel(simulator: Simulator, spec: RunSpec) -> None:
    """Once per process, before the first timed run: compile :func:`filtered_run` and the mesh
    clearance's branch and bound (with a notice on :data:`NOTICE_LOGGER` when numba's cache
    does not hold the run) or load them from the cache, by simulating the first step of
    ``spec`` untimed, so that no run's ``wall_time_s`` includes either."""
    global _loaded
    if _loaded:
        return
    if not is_cached():
        _notices.info("compiling the simulation kernel (once, about %d s)", COMPILE_SECONDS)
    obstacles = simulator.obstacles(spec.r_o)
    run = run_inputs(simulator, spec, obstacles)
    done = filtered_run(
        *run._replace(scene=run.scene._replace(feedforward=run.scene.feedforward[:1]))
    )
    # the mesh clearance's compiled branch and bound too (a robot with builtin meshes)
    simulator.mesh_clearance(run.out.Q[:done], simulator.reference[0][:done], obstacles)
    _loaded = True


class KernelRun(NamedTuple):
    """The arguments of :func:`filtered_run` for one run of a simulator's scenario."""

    controller: ChainModel
    plant: ChainModel
    scene: Scene
    work: RunWork
    out: RunOutputs


def run_inputs(simulator: Simulator, spec: RunSpec, obstacles: Sequence[MovingSphere]) -> KernelRun:
    """The arrays of run ``spec`` of ``simulator``'s scenario, whose ``obstacles`` were built
    with its r_o (:meth:`~cbfsweep.core.simulate.Simulator.obstacles`): the controller's and
    the plant's :class:`ChainModel`; the plant's own dynamics and friction when computed
    torque does not cancel them; the signals of ``Plant.signals``: integral term, delay,
    period, noise, the obstacles the filter sees.

    Raises:
        SolverError: The kernel does not cover the scenario (:class:`KernelModels` ``refusal``:
            a named QP solver, effort limits or another joint type).
    """
    sim_plant, sc = simulator.plant, simulator.scenario
    models = simulator.kernel_models
    if models.refusal is not None:
        raise SolverError(f"the compiled kernel does not cover this scenario: {models.refusal}")
    controller, plant, frames = models.controller, models.plant, models.frames
    assert controller is not None and plant is not None and frames is not None
    r_m2, rsum = sim_plant.pair_radii(obstacles)
    nv = sim_plant.nv
    unlocked = np.ones(nv, dtype=bool)
    unlocked[list(sim_plant.qp.locked)] = False
    limits = simulator.robot.limits
    friction_viscous, friction_coulomb = sc.plant.friction(nv)
    centre = np.array([o.centre for o in obstacles], dtype=float)
    signals, none = sim_plant.signals, np.zeros((0, nv))
    scene = Scene(
        frames=frames,
        q0=sim_plant.q0,
        feedforward=sim_plant.feedforward,
        kp=sim_plant.kp,
        kd=sim_plant.kd,
        dt=sim_plant.dt,
        log_every=sim_plant.log_every,
        centre=centre,
        velocity=np.array([o.velocity for o in obstacles], dtype=float),
        t0=np.array([o.t0 for o in obstacles], dtype=float),
        r_m2=r_m2,
        rsum=rsum,
        k1=float(spec.k1),
        k2=float(spec.k2),
        unlocked=unlocked,
        inertia_metric=sim_plant.qp.metric == INERTIA,
        p_d=simulator.desired_path,
        velocity_limit=np.asarray(limits.velocity, dtype=float),
        effort_limit=np.asarray(limits.effort, dtype=float),
        rk4=sc.integrator == "rk4",
        own_plant=sim_plant.true_plant is not None,
        friction_viscous=friction_viscous,
        friction_coulomb=friction_coulomb,
        ki=0.0 if signals is None else signals.ki,
        q_d=none if signals is None else signals.q_d,
        delay=0 if signals is None else signals.delay,
        period=1 if signals is None else signals.period,
        torque_noise=none if signals is None else signals.noise.torque,
        q_noise=none if signals is None else signals.noise.q,
        v_noise=none if signals is None else signals.noise.v,
        seen_centre=centre if signals is None else centre + signals.centre_error,
        apart=signals is not None and signals.apart,
    )
    work = run_work(controller, plant, frames, len(r_m2))
    out = run_outputs(sim_plant.steps, nv, len(obstacles), len(r_m2))
    return KernelRun(controller, plant, scene, work, out)


def run_result(
    simulator: Simulator, run_id: str, spec: RunSpec, obstacles: Sequence[MovingSphere],
    out: RunOutputs, done: int, wall: float, mesh: bool = True,
) -> RunResult:  # fmt: skip
    """The :class:`RunResult` of run ``run_id`` after :func:`filtered_run` (its outputs
    ``out`` and ``done`` steps) on the arrays of ``obstacles`` (:func:`run_inputs`), as
    ``Simulator.run`` gives it: the metrics of ``Simulator._metrics`` from the accumulators,
    ``min_clearance_mesh`` by the simulator's mesh clearance of the kernel's states against
    the same ``obstacles`` when ``mesh`` (else NaN), and the trajectory's logged rows."""
    sc, nv = simulator.scenario, simulator.robot.nv
    s, dt = out.stats, sc.dt
    finite = done == len(out.H) and bool(
        np.isfinite(out.q_end).all() & np.isfinite(out.v_end).all()
    )
    end_error = (
        float(np.linalg.norm(out.P[done] - simulator.desired_path[-1])) if finite else math.inf
    )
    dist = out.ee_distance
    min_clearance = min(
        float(dist[j]) - o.radius - sc.r_ee if np.isfinite(dist[j]) else math.inf
        for j, o in enumerate(obstacles)
    )
    pairs = out.clearance
    if not np.isfinite(pairs).any():
        arm, body, obstacle = math.nan, 0, 0
    else:
        k = int(np.nanargmin(pairs))
        arm, body, obstacle = float(pairs[k]), k % len(simulator.bodies), k // len(simulator.bodies)
    collided, reached = bool(min_clearance < 0.0), bool(end_error <= sc.reach_tol)
    ratio = float(s[m.MAX_VELOCITY]) if s[m.MAX_VELOCITY] > -np.inf else math.nan
    blew_up = diverged(finite, ratio)
    metrics = Metrics(
        min_clearance=min_clearance, collided=collided,
        min_h=float(s[m.MIN_H]) if np.isfinite(s[m.MIN_H]) else math.nan,
        end_error=end_error, reached=reached, finite=finite,
        good_run=bool(not blew_up and reached and not collided),
        ctrl_effort=float(s[m.EFFORT] * dt), ctrl_effort_dyn=float(s[m.EFFORT_DYN] * dt),
        track_sep=float(s[m.TRACK_SEP] * dt),
        qp_active_fraction=float(s[m.ACTIVE] / done) if done else 0.0,
        qp_failures=int(s[m.FAILED]),
        qp_first_failure_t=float(s[m.FIRST_FAILURE] * dt) if s[m.FAILED] else math.nan,
        max_velocity_ratio=ratio, max_effort_ratio=float(s[m.MAX_EFFORT]), steps=done,
        wall_time_s=wall, min_clearance_arm=arm, collided_arm=bool(arm < 0.0),
        closest_body=simulator.bodies[body].name, closest_obstacle=obstacle,
    )  # fmt: skip
    t_ref = simulator.reference[0]
    if mesh and not metrics.diverged:
        metrics = dataclasses.replace(
            metrics,
            min_clearance_mesh=simulator.mesh_clearance(out.Q[:done], t_ref[:done], obstacles),
        )
    idx = np.arange(0, done, sc.log_every)
    trajectory = np.column_stack([
        t_ref[idx], out.Q[idx], out.V[idx], out.TAU[idx], out.TAU_QP[idx], out.P[idx],
        simulator.desired_path[idx], out.H[idx],
    ])  # fmt: skip
    return RunResult(
        run_id=run_id, spec=spec, solver=simulator.solver,
        metrics=metrics, trajectory=trajectory, columns=trajectory_columns(nv), engine=KERNEL,
    )  # fmt: skip


def simulate_compiled(
    simulator: Simulator, run_id: str, spec: RunSpec, obstacles: Sequence[MovingSphere],
    mesh: bool = True,
) -> RunResult:  # fmt: skip
    """Run ``spec`` of ``simulator``'s scenario, already checked, by :func:`filtered_run`
    (one compiled call) on its ``obstacles`` (built once with its r_o) and return what
    ``Simulator.run`` returns, under ``run_id``; ``wall_time_s`` is the compiled call's."""
    load_kernel(simulator, spec)
    run = run_inputs(simulator, spec, obstacles)
    started = time.perf_counter()
    done = filtered_run(*run)
    wall = time.perf_counter() - started
    return run_result(simulator, run_id, spec, obstacles, run.out, done, wall, mesh)


__all__ = [
    "KernelModels",
    "KernelRun",
    "is_cached",
    "kernel_models",
    "load_kernel",
    "run_inputs",
    "run_result",
    "simulate_compiled",
]
