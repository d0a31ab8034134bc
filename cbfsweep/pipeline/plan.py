"""A plan of runs: where they are simulated (:class:`Execution`), how their results are
stored (:class:`Storing`) and the runs checked and identified (:class:`RunPlan`, which
:func:`~cbfsweep.pipeline.sweep.plan_runs` returns).

:func:`check_specs` refuses an unknown solver or a radius whose obstacle contains the start
pose, once per radius: the runs of a plan are not checked again where they are simulated
(``Simulator.run_planned``). :func:`effective_jobs` resolves ``jobs`` for a backend; neither
simulates or writes.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from ..core.cbf import resolve_solver
from ..core.config import RunSpec, Scenario
from ..exceptions import ConfigError
from .dask_backend import DEFAULT_SCHEDULER_TIMEOUT
from .worker import worker_simulator

logger = logging.getLogger(__name__)

BACKENDS = ("loky", "dask")


@dataclass(frozen=True)
class Execution:
    """Where the runs of a plan are simulated.

    Attributes:
        jobs: loky: worker processes (1 = in this process, -1 = all cores; None: 1).
            dask: concurrent tasks (None: -1 = every worker thread of the cluster).
            In a :class:`RunPlan`, the effective value (:func:`effective_jobs`).
        backend: ``loky`` or ``dask``.
        scheduler: dask: a scheduler address or a ``distributed.Client`` (None: the
            current client).
        scheduler_timeout: dask: seconds to wait for the scheduler at an address to answer
            (:func:`~cbfsweep.pipeline.dask_backend.dask_client`).
    """

    jobs: int | None = None
    backend: str = "loky"
    scheduler: Any = None
    scheduler_timeout: float = DEFAULT_SCHEDULER_TIMEOUT


@dataclass(frozen=True)
class Storing:
    """How the parent process stores the results of a call
    (:func:`~cbfsweep.pipeline.sweep.evaluate`, :func:`~cbfsweep.pipeline.sweep.run_sweep`).

    Attributes:
        commit_every: Longest wait [s] of a result before its batch is committed.
        batch_max: Largest batch (one transaction).
        retry_failed: Simulate again the stored runs of status ``failed`` (a deterministic
            failure fails again; use it after fixing its cause).
    """

    commit_every: float = 2.0
    batch_max: int = 64
    retry_failed: bool = False


@dataclass(frozen=True)
class RunPlan:
    """Runs checked and identified, ready to :func:`~cbfsweep.pipeline.sweep.execute`: what
    :func:`~cbfsweep.pipeline.sweep.plan_runs` returns.

    Attributes:
        scenario: The experiment of every run.
        solver: The resolved QP path (never ``auto``).
        specs: The runs asked for, in order (duplicates kept).
        run_ids: Their run ids, in the same order (computed once, here).
        execution: Backend, scheduler and the effective ``jobs``.
        stamp: The :func:`~cbfsweep.core.config.run_stamp` of (scenario, solver), sent with
            every task so that a worker that would compute other run ids refuses the runs.
    """

    scenario: Scenario
    solver: str
    specs: tuple[RunSpec, ...]
    run_ids: tuple[str, ...]
    execution: Execution
    stamp: str

    @property
    def unique(self) -> dict[str, RunSpec]:
        """The distinct runs, by run id, in the order first asked for."""
        return dict(zip(self.run_ids, self.specs, strict=True))

    def with_scheduler(self, scheduler: Any) -> RunPlan:
        """The same plan run on ``scheduler`` (a ``distributed.Client`` made by the caller)."""
        return replace(self, execution=replace(self.execution, scheduler=scheduler))


def check_specs(scenario: Scenario, solver: str, specs: Sequence[RunSpec]) -> str:
    """Refuse an unknown solver or a radius whose obstacle contains the start pose: the start
    pose is checked once per distinct radius (``Simulator.check``, in ascending r_o, on this
    process's simulator, which also loads the kernel and simulates with ``jobs`` 1).

    Returns the resolved solver name. Nothing is simulated or written.
    """
    resolved = resolve_solver(solver, effort_limits=scenario.torque_limits)
    simulator = worker_simulator(scenario, resolved)
    first_of_radius = {spec.r_o: spec for spec in reversed(specs)}
    for r_o in sorted(first_of_radius):
        simulator.check(first_of_radius[r_o])
    return resolved


def effective_jobs(backend: str, jobs: int | None) -> int:
    """The joblib n_jobs of a backend and a --jobs value (None: loky 1, dask -1 = all).

    loky: more worker processes than cores only costs memory (about 240 MB each) and time,
    so ``jobs`` above :func:`os.cpu_count` is clamped to it, with a warning. Dask: ``jobs``
    is the number of concurrent tasks on the cluster, not bounded by this machine.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if jobs is None:
        return 1 if backend == "loky" else -1
    if isinstance(jobs, bool) or not isinstance(jobs, int) or (jobs < 1 and jobs != -1):
        raise ConfigError(f"jobs must be a positive integer or -1 (all cores), got {jobs!r}")
    cores = os.cpu_count() or 1
    if backend == "loky" and jobs > cores:
        logger.warning("jobs = %d is more than the %d cores here: using %d", jobs, cores, cores)
        return cores
    return jobs
