"""The worker side of a sweep: the tasks a worker runs and what it keeps between them.

A task is :func:`simulate_batch` (the runs of one scenario, the same bits as one by one) or
:func:`simulate_one`: runs the plan checked, simulated under their planned run ids
(``Simulator.run_planned``); a run that raises becomes a ``failed`` record, so a task only
raises for its worker's own set-up, and so do the runs of a task whose stamp
(:func:`~cbfsweep.core.config.run_stamp`) is not this worker's. Each worker thread builds one
:class:`~cbfsweep.core.simulate.Simulator` per (scenario, solver) and reuses it
(:func:`worker_simulator`, the one worker-side cache of the package), on one BLAS/OpenMP
thread; a local worker process ends itself once the sweep that started it is gone
(:func:`watch_parent`). :func:`task_chunks` cuts the runs to do into tasks, for loky and Dask
alike.

loky and Dask pickle the task functions by reference; :mod:`cbfsweep.pipeline.sweep` names
them as its own (their ``__module__``), so that a worker looks them up there.
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from collections.abc import Sequence
from pathlib import Path

from ..core.compiled import load_kernel
from ..core.config import RunSpec, Scenario, run_stamp
from ..core.metrics import KERNEL
from ..core.simulate import Simulator
from ..results.store import RunRecord

_local = threading.local()


def worker_simulator(scenario: Scenario, solver: str) -> Simulator:
    """This thread's simulator of (scenario, solver), built on first use and then reused.

    The one worker-side cache of the package (the sweep and :mod:`cbfsweep.pipeline.validate` use
    it):
    the robot is built once per worker, which also runs on one BLAS/OpenMP thread.
    """
    cache: dict[tuple[Scenario, str], Simulator] | None = getattr(_local, "simulators", None)
    if cache is None:
        cache = _local.simulators = {}
        _limit_threads()
    key = (scenario, solver)
    if key not in cache:
        if len(cache) >= 4:
            cache.pop(next(iter(cache)))
        cache[key] = Simulator(scenario, solver)
    return cache[key]


def _limit_threads() -> None:
    """One BLAS/OpenMP thread per worker (loky sets OMP_NUM_THREADS=1 already; Dask does not)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - scikit-learn depends on it
        return
    threadpool_limits(1)


def _error_text(exc: BaseException) -> str:
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(frames[-1].filename).name}:{frames[-1].lineno})" if frames else ""
    return f"{type(exc).__name__}: {exc}{where}"


_watched_parent: int | None = None


def watch_parent(parent_pid: int) -> None:
    """In a local worker process: exit soon after ``parent_pid`` (the sweep) dies.

    A ``kill -9`` of the sweep gives its loky workers no chance to be told; without this they
    (about 240 MB each) and loky's resource tracker lived on for minutes. A daemon thread
    polls the parent pid every 0.5 s and ends the worker with ``os._exit`` once the worker
    has been re-parented. Does nothing in the parent itself or when already watching.
    """
    global _watched_parent
    if _watched_parent == parent_pid or os.getpid() == parent_pid:
        return
    _watched_parent = parent_pid

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(3)

    threading.Thread(target=watch, name="cbfsweep-parent-watch", daemon=True).start()


def simulate_one(
    scenario: Scenario,
    solver: str,
    spec: RunSpec,
    expected_id: str,
    key: str,
    parent_pid: int | None = None,
    stamp: str | None = None,
) -> RunRecord:
    """One task: simulate ``spec``, checked by the plan, as run ``expected_id``; a run that
    raises becomes a ``failed`` record.

    ``parent_pid``: the sweep's process, when this runs in a local worker process
    (:func:`watch_parent`); None elsewhere (in the sweep's own process, or on Dask).
    ``stamp``: the plan's :func:`~cbfsweep.core.config.run_stamp` (None: not compared).
    """
    if parent_pid is not None:
        watch_parent(parent_pid)
    mismatch = _stamp_mismatch(scenario, solver, stamp)
    if mismatch is not None:
        return RunRecord.failed(expected_id, key, solver, spec, mismatch)
    try:
        (result,) = worker_simulator(scenario, solver).run_planned([(expected_id, spec)])
    except Exception as exc:
        return RunRecord.failed(expected_id, key, solver, spec, _error_text(exc))
    return RunRecord.from_result(result, key)


def _stamp_mismatch(scenario: Scenario, solver: str, stamp: str | None) -> str | None:
    """Why this worker must not simulate a task of the plan whose stamp is ``stamp``: it
    computes another :func:`~cbfsweep.core.config.run_stamp` (another cbfsweep or
    ``SIMULATION_VERSION``), so its rows would be stored under run ids that are not its own.
    None: the stamps agree, or there is none to compare."""
    if stamp is None:
        return None
    mine = run_stamp(scenario, solver)
    if mine == stamp:
        return None
    return f"run id mismatch: this worker's run stamp is {mine}, the plan's {stamp}"


#: Most runs of one task (a task's overhead, about 1 ms with loky, is shared by its runs; fewer
#: runs per task give smoother progress and a shorter tail).
TASK_RUNS = 64


def task_chunks(
    todo: Sequence[tuple[str, RunSpec]], jobs: int | None
) -> list[list[tuple[str, RunSpec]]]:
    """``todo`` cut into tasks: at most :data:`TASK_RUNS` runs, and with several workers at
    least two tasks per worker when there are enough runs (so that the workers finish
    together)."""
    workers = max(1, jobs or 1)
    size = TASK_RUNS if workers == 1 else -(-len(todo) // (2 * workers))
    size = max(1, min(TASK_RUNS, size))
    return [list(todo[i : i + size]) for i in range(0, len(todo), size)]


def load_kernel_here(scenario: Scenario, solver: str, spec: RunSpec) -> None:
    """In the sweep's own process, before any worker starts: compile the simulation kernel, or
    load it from numba's cache, when the scenario runs on it (with one notice if it must
    compile), so that the workers load it from the cache instead of each compiling it."""
    simulator = worker_simulator(scenario, solver)
    if simulator.engine == KERNEL:
        load_kernel(simulator, spec)


def simulate_batch(
    scenario: Scenario,
    solver: str,
    items: Sequence[tuple[str, RunSpec]],
    key: str,
    parent_pid: int | None = None,
    stamp: str | None = None,
) -> list[RunRecord]:
    """One task: simulate the (run id, spec) ``items`` of one scenario, checked by the plan
    (``Simulator.run_planned``, the same bits as one by one). If the batch raises, each run is
    simulated alone, so that only the runs that raise become ``failed`` records; ``stamp`` as
    for :func:`simulate_one`."""
    if parent_pid is not None:
        watch_parent(parent_pid)
    mismatch = _stamp_mismatch(scenario, solver, stamp)
    if mismatch is not None:
        return [RunRecord.failed(rid, key, solver, spec, mismatch) for rid, spec in items]
    try:
        results = worker_simulator(scenario, solver).run_planned(items)
    except Exception:
        return [simulate_one(scenario, solver, spec, rid, key) for rid, spec in items]
    return [RunRecord.from_result(result, key) for result in results]
