"""The arrays of one compiled filtered run (:func:`.run.filtered_run`) of a simulator's run.

:func:`run_inputs` reads a :class:`~cbfsweep.core.simulate.Simulator` (its plant constants,
obstacles, pair radii, locked joints, desired path and limits) into the run's
:class:`~.run.Scene`, work and output arrays, with the controller's and the plant's model as
two :class:`~.model.ChainModel` values of the simulator's robot; :func:`simulate_compiled`
runs it and returns what ``Simulator.run`` returns: :func:`run_result` turns the accumulators
of :mod:`.metrics` into the metrics ``Simulator._metrics`` computes from a whole trace.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ...exceptions import SolverError
from ..cbf import CLOSED_FORM
from ..config import RunSpec, run_id
from ..metrics import Metrics, RunResult, diverged, trajectory_columns
from . import metrics as m
from .model import ChainModel, chain_model, frame_set
from .run import RunOutputs, RunWork, Scene, filtered_run, run_outputs, run_work

if TYPE_CHECKING:
    from ..simulate import Simulator


class KernelRun(NamedTuple):
    """The arguments of :func:`filtered_run` for one run of a simulator's scenario."""

    controller: ChainModel
    plant: ChainModel
    scene: Scene
    work: RunWork
    out: RunOutputs


def run_inputs(simulator: Simulator, spec: RunSpec) -> KernelRun:
    """The arrays of run ``spec`` of ``simulator``'s scenario (the controller's and the
    plant's model are both the simulator's robot, as two :class:`ChainModel` values).

    Raises:
        SolverError: The simulator's filter is not the closed-form path (a named QP solver or
            effort limits), which the kernel does not have.
    """
    sim_plant, sc = simulator.plant, simulator.scenario
    if sim_plant.qp.solver != CLOSED_FORM or sim_plant.qp.effort_limit is not None:
        raise SolverError(
            f"the compiled run has the closed-form filter only, not {sim_plant.qp.solver!r}"
            + (" with effort limits" if sim_plant.qp.effort_limit is not None else "")
        )
    controller, plant = chain_model(sim_plant.model), chain_model(sim_plant.model)
    frames = frame_set(sim_plant.model, list(sim_plant.frame_ids))
    obstacles = simulator.obstacles(spec.r_o)
    r_m2, rsum = sim_plant.pair_radii(spec.r_o)
    nv = sim_plant.nv
    unlocked = np.ones(nv, dtype=bool)
    unlocked[list(sim_plant.qp.locked)] = False
    limits = simulator.robot.limits
    scene = Scene(
        frames, sim_plant.q0, sim_plant.feedforward, sim_plant.kp, sim_plant.kd, sim_plant.dt,
        sim_plant.log_every, np.array([o.centre for o in obstacles], dtype=float),
        np.array([o.velocity for o in obstacles], dtype=float),
        np.array([o.t0 for o in obstacles], dtype=float), r_m2, rsum, float(spec.k1),
        float(spec.k2), unlocked, simulator.desired_path,
        np.asarray(limits.velocity, dtype=float), np.asarray(limits.effort, dtype=float),
        sc.integrator == "rk4", False,
    )  # fmt: skip
    work = run_work(controller, plant, frames, len(r_m2))
    out = run_outputs(sim_plant.steps, nv, len(obstacles), len(r_m2))
    return KernelRun(controller, plant, scene, work, out)


def run_result(
    simulator: Simulator, spec: RunSpec, out: RunOutputs, done: int, wall: float,
    mesh: bool = True,
) -> RunResult:  # fmt: skip
    """The :class:`RunResult` of a finished :func:`filtered_run` (its outputs ``out`` and
    ``done`` steps), as ``Simulator.run`` gives it: the metrics of ``Simulator._metrics``
    from the accumulators, ``min_clearance_mesh`` by the simulator's mesh clearance of the
    kernel's states when ``mesh`` (else NaN), and the trajectory's logged rows."""
    sc, nv = simulator.scenario, simulator.robot.nv
    obstacles = simulator.obstacles(spec.r_o)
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
        run_id=run_id(sc, spec, simulator.solver), spec=spec, solver=simulator.solver,
        metrics=metrics, trajectory=trajectory, columns=trajectory_columns(nv),
    )  # fmt: skip


def simulate_compiled(simulator: Simulator, spec: RunSpec, mesh: bool = True) -> RunResult:
    """Run ``spec`` of ``simulator``'s scenario by :func:`filtered_run` (one compiled call)
    and return what ``Simulator.run`` returns; ``wall_time_s`` is the compiled call's."""
    simulator.check(spec)
    run = run_inputs(simulator, spec)
    started = time.perf_counter()
    done = filtered_run(*run)
    wall = time.perf_counter() - started
    return run_result(simulator, spec, run.out, done, wall, mesh)


__all__ = ["KernelRun", "run_inputs", "run_result", "simulate_compiled"]
