"""Grids -> runs: simulate what the store lacks in joblib workers and store it as it arrives.

The way into the sweep engine. Preparation happens once: :func:`plan_runs` checks the solver,
the robot, the radii and the jobs/backend and computes the run ids, giving an immutable
:class:`~cbfsweep.pipeline.plan.RunPlan`. :func:`execute`, the engine every strategy shares
(the grid sweep, the searches, validate), then looks up the run ids already stored, starts (or
resumes) the ``sweeps`` row (:mod:`~cbfsweep.pipeline.provenance`), simulates the rest in tasks
of several runs (:mod:`~cbfsweep.pipeline.worker`: each worker process builds one
:class:`~cbfsweep.core.simulate.Simulator` per scenario and solver and reuses it; on loky here,
on Dask in :mod:`~cbfsweep.pipeline.dask_backend`), and the parent process — the only writer
— stores the results in batches, one transaction each, as they arrive
(:mod:`~cbfsweep.pipeline.batch_writer`). Every run is deterministic, so the rows never depend
on ``jobs``, the backend or the completion order; an interrupted call is finished by calling
it again. :func:`sweep_grid` is the bookkeeping of one grid sweep ("nothing to do");
:func:`evaluate` and :func:`run_sweep` are plan-and-execute for callers without a plan. Every
public name of those modules that a caller needs is importable from here. See
``docs/results.md``."""

from __future__ import annotations

import logging
import os
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import replace
from typing import Any

from joblib import Parallel, delayed, parallel_config

from ..core.cbf import AUTO
from ..core.config import RunSpec, Scenario, run_id, run_stamp, scenario_hash
from ..exceptions import ConfigError
from ..results.store import RunRecord, Store
from .batch_writer import BatchWriter
from .dask_backend import (
    DEFAULT_SCHEDULER_TIMEOUT,
    SCHEDULER_SCHEMES,
    ClusterError,
    check_scheduler_address,
    check_scheduler_timeout,
    dask_client,
    simulate_on_dask,
)
from .grids import Grid
from .outcomes import Evaluation, ProgressCallback, SweepProgress, SweepSummary
from .plan import BACKENDS, Execution, RunPlan, Storing, check_specs, effective_jobs
from .provenance import RECORDED_PACKAGES, NewSweep, provenance, start_sweep
from .worker import (
    TASK_RUNS,
    load_kernel_here,
    simulate_batch,
    simulate_one,
    task_chunks,
    watch_parent,
    worker_simulator,
)

logger = logging.getLogger(__name__)

# loky and Dask pickle a task's function by reference (its module and name): the tasks are
# named as this module's, so that a worker resolves cbfsweep.pipeline.sweep.simulate_one (a
# `dask worker --preload` that replaces it there is what the worker runs).
simulate_one.__module__ = simulate_batch.__module__ = __name__


def plan_runs(
    scenario: Scenario,
    specs: Sequence[RunSpec],
    solver: str = AUTO,
    *,
    execution: Execution = Execution(),
) -> RunPlan:
    """Check ``specs`` once (the start pose once per radius: :func:`check_specs`) and compute
    their run ids, once each; nothing is simulated or written.

    Raises:
        ConfigError: Invalid backend or jobs, a scheduler without the dask backend, a
            malformed scheduler address or timeout, an unknown solver, a robot whose joint
            count the store cannot hold, or a radius whose obstacle contains the start pose
            (ScenarioError).
    """
    n_jobs = effective_jobs(execution.backend, execution.jobs)
    if execution.scheduler is not None and execution.backend != "dask":
        raise ConfigError(
            "{scheduler} needs {backend} dask",
            inputs=("scheduler", "backend"),
            value=execution.scheduler,
        )
    if execution.backend == "dask":
        check_scheduler_timeout(execution.scheduler_timeout)
        if isinstance(execution.scheduler, str):
            check_scheduler_address(execution.scheduler, in_process=True)
    resolved = check_specs(scenario, solver, specs)
    return RunPlan(
        scenario,
        resolved,
        tuple(specs),
        tuple(run_id(scenario, spec, resolved) for spec in specs),
        replace(execution, jobs=n_jobs),
        run_stamp(scenario, resolved),
    )


def execute(
    store: Store,
    plan: RunPlan,
    *,
    sweep: int | NewSweep,
    progress: ProgressCallback | None = None,
    storing: Storing = Storing(),
) -> Evaluation:
    """Look up the stored runs of ``plan`` once, simulate the rest and store them.

    ``sweep``: the id of a ``sweeps`` row to attach the runs to (its caller finishes it), or
    the :class:`NewSweep` this call records, resumes and finishes. ``storing``: batches and
    ``retry_failed`` (:class:`Storing`); ``progress`` that of :func:`evaluate`.
    """
    unique = plan.unique
    existing = store.existing_run_ids(unique, include_failed=not storing.retry_failed)
    opened = _open_sweep(store, plan, sweep, existing)
    if isinstance(opened, Evaluation):
        return opened
    sweep_id = opened
    key = store.add_scenario(plan.scenario)
    store.link_runs(sweep_id, existing)
    counts = Counter(row["status"] for row in store.runs_by_id(existing).values())
    todo = [(rid, spec) for rid, spec in unique.items() if rid not in existing]
    logger.info(
        "%d runs: %d stored already, %d to simulate (%s, jobs=%d)",
        len(unique),
        len(existing),
        len(todo),
        plan.execution.backend,
        plan.execution.jobs,
    )

    def report(simulated: int) -> None:
        if progress is not None:
            progress(SweepProgress(len(unique), len(existing), len(todo), simulated, dict(counts)))

    report(0)
    writer = BatchWriter(store, sweep_id, storing.commit_every, storing.batch_max)
    simulated = 0
    try:
        for task in _execute(todo, plan, key):
            for record in task:
                _log_failure(record)
                writer.add(record)
                simulated += 1
                counts[record.status] += 1
                report(simulated)
            writer.task_done(len(task))
    finally:
        writer.flush()
    if isinstance(sweep, NewSweep):
        store.finish_sweep(sweep_id)
    stored = store.runs_by_id(unique)
    return Evaluation(sweep_id, [stored[rid] for rid in plan.run_ids], len(existing), simulated)


def _open_sweep(
    store: Store, plan: RunPlan, sweep: int | NewSweep, existing: set[str]
) -> int | Evaluation:
    """The id of the ``sweeps`` row the runs go to (``sweep`` itself, or the row of a
    :class:`NewSweep` started or resumed), or the :class:`Evaluation` of a finished sweep when
    there is nothing to do (every run stored and ``reuse_finished``)."""
    if not isinstance(sweep, NewSweep):
        return sweep
    unique = plan.unique
    grid_json = sweep.json_of(plan)
    if sweep.reuse_finished and len(existing) == len(unique):
        previous = store.matching_sweep(grid_json, scenario_hash(plan.scenario), plan.solver)
        if previous is not None and previous[1] is not None:
            stored = store.runs_by_id(unique)
            rows = [stored[rid] for rid in plan.run_ids]
            return Evaluation(previous[0], rows, len(existing), 0, nothing_to_do=True)
    return start_sweep(
        store,
        name=sweep.name,
        grid_json=grid_json,
        scenario=plan.scenario,
        solver=plan.solver,
        n_runs=len(unique),
        backend=plan.execution.backend,
        jobs=plan.execution.jobs or 1,
    )


def _log_failure(record: RunRecord) -> None:
    if record.status in ("failed", "diverged"):
        logger.warning(
            "run r_o=%g k1=%g k2=%g %s: %s",
            record.spec.r_o,
            record.spec.k1,
            record.spec.k2,
            record.status,
            record.error,
        )


def _execute(
    todo: Sequence[tuple[str, RunSpec]], plan: RunPlan, key: str
) -> Iterator[list[RunRecord]]:
    """The records of ``todo``, one list per finished task, in completion order."""
    if not todo:
        return
    scenario, solver, stamp = plan.scenario, plan.solver, plan.stamp
    jobs, backend = plan.execution.jobs, plan.execution.backend
    load_kernel_here(scenario, solver, todo[0][1])
    if backend == "dask":
        yield from simulate_on_dask(
            todo,
            scenario,
            solver,
            key,
            jobs=jobs,
            scheduler=plan.execution.scheduler,
            timeout=plan.execution.scheduler_timeout,
            stamp=stamp,
        )
        return
    chunks = task_chunks(todo, jobs)
    if jobs == 1 or len(chunks) == 1:
        for chunk in chunks:
            yield simulate_batch(scenario, solver, chunk, key, stamp=stamp)
        return
    parent = os.getpid()
    tasks = (
        delayed(simulate_batch)(scenario, solver, chunk, key, parent, stamp) for chunk in chunks
    )
    with parallel_config(backend="loky", inner_max_num_threads=1):
        parallel = Parallel(n_jobs=jobs, return_as="generator_unordered", batch_size=1)
        for records in parallel(tasks):
            yield list(records)


def evaluate(
    store: Store,
    scenario: Scenario,
    specs: Sequence[RunSpec],
    solver: str = AUTO,
    *,
    execution: Execution = Execution(),
    storing: Storing = Storing(),
    sweep: int | NewSweep = NewSweep("evaluate"),
    progress: ProgressCallback | None = None,
) -> list[dict[str, Any]]:
    """The stored ``runs`` rows of ``specs``, simulating (and storing) those not stored yet.

    :func:`plan_runs` then :func:`execute`, for a caller that has no plan.

    Args:
        store: An open results database; this process is its writer.
        scenario: The experiment of every spec.
        specs: Runs to evaluate; duplicates are simulated once.
        solver: ``auto``, ``closed-form`` or a qpsolvers backend (resolved once, here).
        execution: Where the runs are simulated (:class:`Execution`: jobs, backend, scheduler;
            default: in this process).
        storing: How the results are stored (:class:`Storing`: batches, ``retry_failed``).
        sweep: The id of a ``sweeps`` row to attach the runs to (its caller finishes it), or
            the :class:`NewSweep` this call records (default: one named ``evaluate``).
        progress: Called with a :class:`SweepProgress` at the start and after each run.

    Returns:
        One dict per spec, in order, with every ``runs`` column (flags as bool, NULL floats
        as NaN). A run that raised has status ``failed`` and its ``error``; one whose state
        became non-finite has status ``diverged``.

    Raises:
        ConfigError: Invalid solver, backend or jobs, or a radius whose obstacle contains the
            start pose (ScenarioError) — before anything is simulated or written.
        StoreError: The database could not be written.
        KeyboardInterrupt: After storing every result received; call again to resume.
    """
    plan = plan_runs(scenario, specs, solver, execution=execution)
    return execute(store, plan, sweep=sweep, progress=progress, storing=storing).rows


def sweep_grid(
    store: Store,
    grid: Grid,
    plan: RunPlan,
    *,
    progress: ProgressCallback | None = None,
    storing: Storing = Storing(),
) -> SweepSummary:
    """Run the runs of ``plan`` (``grid``'s specs) not stored yet, as the sweep of ``grid``.

    When every run is stored and the same sweep (grid, scenario, solver) finished before,
    nothing is simulated or written and ``nothing_to_do`` is True. ``storing`` as for
    :func:`evaluate` (``retry_failed``: also simulate again the stored runs of status
    ``failed``).
    """
    started = time.perf_counter()
    result = execute(
        store,
        plan,
        sweep=NewSweep(grid.name, grid.to_json(), reuse_finished=True),
        progress=progress,
        storing=storing,
    )
    # nothing to do: the runs counted once each, as the stored runs of the grid
    rows = (
        list({row["run_id"]: row for row in result.rows}.values())
        if result.nothing_to_do
        else result.rows
    )
    return SweepSummary(
        result.sweep_id,
        grid.name,
        len(plan.unique),
        result.reused,
        result.simulated,
        dict(Counter(row["status"] for row in rows)),
        time.perf_counter() - started,
        nothing_to_do=result.nothing_to_do,
    )


def run_sweep(
    store: Store,
    grid: Grid,
    scenario: Scenario,
    solver: str = AUTO,
    *,
    execution: Execution = Execution(),
    storing: Storing = Storing(),
    progress: ProgressCallback | None = None,
) -> SweepSummary:
    """Run every run of ``grid`` not stored yet, recording (or resuming) its ``sweeps`` row.

    :func:`plan_runs` then :func:`sweep_grid`, for a caller that has no plan; ``execution``
    and ``storing`` as for :func:`evaluate`.
    """
    plan = plan_runs(scenario, grid.specs(), solver, execution=execution)
    return sweep_grid(store, grid, plan, progress=progress, storing=storing)


__all__ = [
    "BACKENDS",
    "DEFAULT_SCHEDULER_TIMEOUT",
    "RECORDED_PACKAGES",
    "SCHEDULER_SCHEMES",
    "TASK_RUNS",
    "ClusterError",
    "Evaluation",
    "Execution",
    "NewSweep",
    "ProgressCallback",
    "RunPlan",
    "Storing",
    "SweepProgress",
    "SweepSummary",
    "check_scheduler_address",
    "check_scheduler_timeout",
    "check_specs",
    "dask_client",
    "effective_jobs",
    "evaluate",
    "execute",
    "load_kernel_here",
    "plan_runs",
    "provenance",
    "run_sweep",
    "simulate_batch",
    "simulate_one",
    "start_sweep",
    "sweep_grid",
    "task_chunks",
    "watch_parent",
    "worker_simulator",
]
