"""Grids -> runs: simulate what the store lacks in joblib workers and store it as it arrives.

Preparation happens once: :func:`plan_runs` checks the solver, the robot, the radii and the
jobs/backend and computes the run ids, giving an immutable :class:`RunPlan`. :func:`execute`,
the engine every strategy shares (the grid sweep, the searches, validate), then looks up the
run ids already stored, starts (or resumes) the ``sweeps`` row, simulates the rest (one
simulation per joblib task; each worker process builds one
:class:`~cbfsweep.core.simulate.Simulator` per scenario and solver and reuses it), and the parent
process — the only writer — stores the results in batches, one transaction each, as they
arrive. Every run is deterministic, so the rows never depend on ``jobs``, the backend or the
completion order; an interrupted call is finished by calling it again. :func:`sweep_grid` is
the bookkeeping of one grid sweep ("nothing to do"); :func:`evaluate` and :func:`run_sweep`
are plan-and-execute for callers without a plan. See ``docs/results.md``."""

from __future__ import annotations

import importlib.metadata
import json
import logging
import math
import os
import platform
import re
import subprocess
import threading
import time
import traceback
import uuid
from collections import Counter, deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from joblib import Parallel, delayed, parallel_config

from ..core.cbf import AUTO, resolve_solver
from ..core.compiled import load_kernel
from ..core.config import RunSpec, Scenario, run_id, scenario_hash
from ..core.metrics import KERNEL
from ..core.simulate import Simulator
from ..exceptions import CbfsweepError, ConfigError
from ..results.store import STATUSES, RunRecord, Store
from .grids import Grid

logger = logging.getLogger(__name__)

BACKENDS = ("loky", "dask")


class ClusterError(CbfsweepError):
    """The Dask scheduler was lost, or a worker could not run a task (docs/distributed.md).

    The runs that arrived before are stored; rerunning the same command resumes.
    """


#: Packages whose versions each sweep records.
RECORDED_PACKAGES = (
    "cbfsweep",
    "pin",
    "numpy",
    "scipy",
    "qpsolvers",
    "clarabel",
    "daqp",
    "pandas",
    "pyarrow",
    "joblib",
    "dask",
    "distributed",
)


@dataclass(frozen=True)
class SweepProgress:
    """Where an :func:`evaluate` call is, passed to its ``progress`` callback.

    Attributes:
        total: Distinct runs asked for.
        reused: Of those, already stored when the call started (not simulated again).
        to_run: Runs to simulate in this call (total − reused).
        simulated: Runs simulated and handed to the store so far in this call.
        counts: Runs per status so far, reused ones included (keys: :data:`STATUSES`).
    """

    total: int
    reused: int
    to_run: int
    simulated: int
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def good(self) -> int:
        return self.counts.get("good", 0)

    @property
    def collided(self) -> int:
        return self.counts.get("collided", 0)

    @property
    def stalled(self) -> int:
        return self.counts.get("stalled", 0)

    @property
    def failed(self) -> int:
        """Runs that raised or diverged."""
        return self.counts.get("failed", 0) + self.counts.get("diverged", 0)


ProgressCallback = Callable[[SweepProgress], None]


@dataclass(frozen=True)
class SweepSummary:
    """What :func:`run_sweep` did.

    Attributes:
        sweep_id: The ``sweeps`` row (the finished one when there was nothing to do).
        grid: Grid name.
        total: Distinct runs of the grid.
        reused: Runs already stored before this call.
        simulated: Runs simulated by this call.
        counts: Runs of the grid per status.
        wall_time_s: Duration of the call [s].
        nothing_to_do: Every run was stored and the same sweep had finished before.
    """

    sweep_id: int
    grid: str
    total: int
    reused: int
    simulated: int
    counts: dict[str, int]
    wall_time_s: float
    nothing_to_do: bool

    def as_dict(self) -> dict[str, Any]:
        return {
            "sweep_id": self.sweep_id,
            "grid": self.grid,
            "total": self.total,
            "reused": self.reused,
            "simulated": self.simulated,
            **{status: self.counts.get(status, 0) for status in STATUSES},
            "wall_time_s": self.wall_time_s,
            "runs_per_s": (
                self.simulated / self.wall_time_s
                if self.simulated and self.wall_time_s > 0
                else None
            ),
            "nothing_to_do": self.nothing_to_do,
        }


# -- in the worker -----------------------------------------------------------------------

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
) -> RunRecord:
    """One task: simulate ``spec``; a run that raises becomes a ``failed`` record.

    ``parent_pid``: the sweep's process, when this runs in a local worker process
    (:func:`watch_parent`); None elsewhere (in the sweep's own process, or on Dask).
    """
    if parent_pid is not None:
        watch_parent(parent_pid)
    try:
        result = worker_simulator(scenario, solver).run(spec)
    except Exception as exc:
        return RunRecord.failed(expected_id, key, solver, spec, _error_text(exc))
    if result.run_id != expected_id:
        return RunRecord.failed(
            expected_id, key, solver, spec, f"run id mismatch: simulated {result.run_id}"
        )
    return RunRecord.from_result(result, key)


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
) -> list[RunRecord]:
    """One task: simulate runs of one scenario (``Simulator.run_batch``, the same bits as one
    by one). If the batch raises, each run is simulated alone, so that only the runs that
    raise become ``failed`` records."""
    if parent_pid is not None:
        watch_parent(parent_pid)
    try:
        results = worker_simulator(scenario, solver).run_batch([spec for _, spec in items])
    except Exception:
        return [simulate_one(scenario, solver, spec, rid, key) for rid, spec in items]
    records = []
    for (rid, spec), result in zip(items, results, strict=True):
        if result.run_id != rid:
            records.append(
                RunRecord.failed(
                    rid, key, solver, spec, f"run id mismatch: simulated {result.run_id}"
                )
            )
        else:
            records.append(RunRecord.from_result(result, key))
    return records


# -- in the parent -----------------------------------------------------------------------


def check_specs(scenario: Scenario, solver: str, specs: Sequence[RunSpec]) -> str:
    """Refuse an unknown solver or a radius whose obstacle contains the start pose.

    Returns the resolved solver name. Nothing is simulated or written.
    """
    resolved = resolve_solver(solver, effort_limits=scenario.torque_limits)
    simulator = worker_simulator(scenario, resolved)
    for r_o in sorted({spec.r_o for spec in specs}):
        simulator.check(RunSpec(r_o, 1.0, 1.0))
    return resolved


def provenance() -> tuple[dict[str, str], str | None, dict[str, Any]]:
    """(package versions, git revision or None, machine) recorded with every sweep."""
    packages = {"python": platform.python_version()}
    for name in RECORDED_PACKAGES:
        try:
            packages[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    machine = {
        "hostname": platform.node(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }
    return packages, _git_revision(), machine


def _git_revision() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}+dirty" if dirty else head or None


def start_sweep(
    store: Store,
    *,
    name: str,
    grid_json: str,
    scenario: Scenario,
    solver: str,
    n_runs: int,
    backend: str = "loky",
    jobs: int = 1,
) -> int:
    """A ``sweeps`` row with this process's provenance (or the unfinished one to resume)."""
    packages, git_revision, machine = provenance()
    return store.begin_sweep(
        grid_name=name,
        grid_json=grid_json,
        scenario=scenario,
        solver=resolve_solver(solver, effort_limits=scenario.torque_limits),
        n_runs=n_runs,
        backend=backend,
        jobs=jobs,
        packages=packages,
        git_revision=git_revision,
        machine=machine,
    )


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


class _BatchWriter:
    """Collects records and stores them, one transaction per batch.

    A batch is flushed when it holds ``batch_max`` records or its oldest record waited
    ``commit_every`` seconds, at the end of a task of more than one run (:meth:`task_done`:
    the next task may take long, or never end, as one a lost worker holds), and on
    :meth:`flush` (end of the call or an interruption). Tasks of one run are committed by
    the first two rules only, so that a sweep of single runs does not commit every run.
    """

    def __init__(self, store: Store, sweep_id: int, commit_every: float, batch_max: int) -> None:
        self.store, self.sweep_id = store, sweep_id
        self.commit_every, self.batch_max = commit_every, batch_max
        self.batch: list[RunRecord] = []
        self.oldest = 0.0

    def add(self, record: RunRecord) -> None:
        if not self.batch:
            self.oldest = time.monotonic()
        self.batch.append(record)
        if len(self.batch) >= self.batch_max or time.monotonic() - self.oldest >= self.commit_every:
            self.flush()

    def task_done(self, runs: int) -> None:
        """A task of ``runs`` runs has had all its records added: flush if it had more than
        one run, or if a flush is due."""
        if runs > 1 or (self.batch and time.monotonic() - self.oldest >= self.commit_every):
            self.flush()

    def flush(self) -> None:
        if self.batch:
            batch, self.batch = self.batch, []
            self.store.write_results(batch, self.sweep_id)


def _execute(
    todo: Sequence[tuple[str, RunSpec]], plan: RunPlan, key: str
) -> Iterator[list[RunRecord]]:
    """The records of ``todo``, one list per finished task, in completion order."""
    if not todo:
        return
    scenario, solver = plan.scenario, plan.solver
    jobs, backend = plan.execution.jobs, plan.execution.backend
    load_kernel_here(scenario, solver, todo[0][1])
    if backend == "loky":
        chunks = task_chunks(todo, jobs)
        if jobs == 1 or len(chunks) == 1:
            for chunk in chunks:
                yield simulate_batch(scenario, solver, chunk, key)
            return
        parent = os.getpid()
        tasks = (delayed(simulate_batch)(scenario, solver, chunk, key, parent) for chunk in chunks)
        with parallel_config(backend="loky", inner_max_num_threads=1):
            parallel = Parallel(n_jobs=jobs, return_as="generator_unordered", batch_size=1)
            for records in parallel(tasks):
                yield list(records)
        return
    yield from _execute_dask(todo, plan, key)


def _execute_dask(
    todo: Sequence[tuple[str, RunSpec]], plan: RunPlan, key: str
) -> Iterator[list[RunRecord]]:
    """The records of ``todo`` simulated on a Dask cluster, one list per finished task, in
    completion order.

    The runs go out in batches (:func:`task_chunks` for the cluster's worker
    threads, or ``jobs`` if fewer; a batch of one run is a ``simulate_one`` task), one future
    per batch, at most ``jobs`` in flight (-1: all submitted, the scheduler queues them). A
    worker lost while it runs a task is the scheduler's to handle: the task runs again
    elsewhere, and after ``distributed.scheduler.allowed-failures`` lost workers (default 3)
    it errs with ``KilledWorker``. A batch that errs so is sent again as one task per run, so
    that only the run that kills its workers is lost; a single run that errs so becomes a
    ``failed`` record and the sweep goes on. (joblib's Dask backend hung here instead.) A lost
    scheduler, or a task that errs for any other reason, ends the call with
    :class:`ClusterError`; what arrived is stored by the caller.
    """
    import distributed

    client, own_client = dask_client(plan.execution.scheduler, plan.execution.scheduler_timeout)
    scenario, solver, jobs = plan.scenario, plan.solver, plan.execution.jobs
    token = uuid.uuid4().hex[:8]  # task keys unique to this call, readable on the dashboard
    threads = sum(client.nthreads().values())
    if jobs is not None and jobs >= 1:
        threads = min(threads, jobs) if threads else jobs
    waiting = deque(task_chunks(todo, threads))
    in_flight: dict[Any, list[tuple[str, RunSpec]]] = {}
    completed = distributed.as_completed()

    def submit(chunk: list[tuple[str, RunSpec]]) -> None:
        first = chunk[0][0]
        if len(chunk) == 1:
            rid, spec = chunk[0]
            future = client.submit(
                simulate_one, scenario, solver, spec, rid, key, key=f"simulate_one-{rid}-{token}"
            )
        else:
            future = client.submit(
                simulate_batch, scenario, solver, chunk, key,
                key=f"simulate_batch-{first}-{len(chunk)}-{token}",
            )  # fmt: skip
        in_flight[future] = chunk
        completed.add(future)

    def submit_next() -> None:
        if waiting:
            submit(waiting.popleft())

    try:
        for _ in range(len(waiting) if jobs is None or jobs < 1 else jobs):
            submit_next()
        for future in completed:
            chunk = in_flight.pop(future)
            records = _dask_records(future, chunk, key, solver, client)
            future.release()
            if records is None:  # a batch that killed its workers: one task per run
                logger.warning(
                    "a batch of %d runs killed its Dask workers; its runs go out one by one",
                    len(chunk),
                )
                waiting.extendleft([item] for item in reversed(chunk))
            submit_next()
            if records:
                yield records
    finally:
        if in_flight:
            client.cancel(list(in_flight), force=True)
        if own_client:
            client.close()


def _dask_records(
    future: Any, chunk: list[tuple[str, RunSpec]], key: str, solver: str, client: Any
) -> list[RunRecord] | None:
    """The records of one finished future (a batch, or a single run); None for a batch of
    several runs that killed its workers; a single run that did becomes ``failed``.

    ``future.result()`` waits when the result was lost with its worker after the future
    finished (Dask computes it again).

    Raises:
        ClusterError: The future was cancelled (the scheduler was lost) or the task raised
            (simulate_one and simulate_batch catch the simulation's errors, so this is the
            worker's setup: e.g. cbfsweep missing or of another version there).
    """
    import distributed

    try:
        result = future.result()
    except distributed.KilledWorker as exc:
        if len(chunk) > 1:
            return None
        # "Attempted to run task ... on N different workers, but all those workers died
        # while running it. The last worker ..."; N = allowed-failures + 1
        first = str(exc).split(". ")[0]
        rid, spec = chunk[0]
        return [RunRecord.failed(rid, key, solver, spec, f"KilledWorker: {first}")]
    except CancelledError:
        address = getattr(client.scheduler, "address", "")
        raise ClusterError(
            f"lost the Dask scheduler {address} (the client cancelled every run in flight); "
            "the runs that arrived are stored: restart the scheduler and workers, then rerun "
            "the same command to resume"
        ) from None
    except Exception as exc:
        _, spec = chunk[0]
        what = (
            f"run r_o={spec.r_o:g} k1={spec.k1:g} k2={spec.k2:g}"
            if len(chunk) == 1
            else f"batch of {len(chunk)} runs from r_o={spec.r_o:g} k1={spec.k1:g} k2={spec.k2:g}"
        )
        raise ClusterError(
            f"a Dask worker could not run the task of {what}: {type(exc).__name__}: {exc} "
            "(is the same cbfsweep installed on every worker?)"
        ) from None
    return [result] if isinstance(result, RunRecord) else list(result)


#: Seconds a sweep waits for its Dask scheduler to answer (to connect, then to say it is a
#: Dask scheduler) before it gives up: the default of ``--scheduler-timeout``.
DEFAULT_SCHEDULER_TIMEOUT = 10.0
#: The address schemes by which another process reaches a scheduler (a bare HOST:PORT is tcp).
SCHEDULER_SCHEMES = ("tcp", "tls")
#: A scheduler of this process (``LocalCluster(processes=False)``): library callers only.
_IN_PROCESS_SCHEME = "inproc"
_HOST = re.compile(r"\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+")


def check_scheduler_address(address: str, *, in_process: bool = False) -> str:
    """``address`` if it names a Dask scheduler another process can reach, else ConfigError.

    Accepted: ``tcp://HOST:PORT``, ``tls://HOST:PORT`` and ``HOST:PORT`` (tcp); HOST a name,
    an IPv4 address or a bracketed IPv6 one (``[::1]``), PORT 1..65535. With ``in_process``,
    also the ``inproc://`` address of a scheduler in this process.

    Raises:
        ConfigError: Anything else (empty, no port, another scheme such as ``file://``, a
            path after the port), naming what was received.
    """
    text = str(address)
    expected = "a Dask scheduler address is tcp://HOST:PORT, tls://HOST:PORT or HOST:PORT"
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    if in_process and scheme == _IN_PROCESS_SCHEME and rest.count("/") == 2:
        return text
    if scheme not in SCHEDULER_SCHEMES:
        raise ConfigError(f"{expected}, got {text!r} (scheme {scheme!r})")
    host, colon, port = rest.rpartition(":")
    if not colon or not port:
        raise ConfigError(f"{expected}, got {text!r} (no port)")
    if not port.isascii() or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError(f"{expected}, got {text!r} (the port must be 1 to 65535)")
    if not _HOST.fullmatch(host):
        raise ConfigError(f"{expected}, got {text!r} (no host name or address before the port)")
    return text


def check_scheduler_timeout(seconds: float) -> float:
    """``seconds`` if it is a finite number > 0, else ConfigError."""
    if (
        isinstance(seconds, bool)
        or not isinstance(seconds, int | float)
        or not math.isfinite(seconds)
        or seconds <= 0
    ):
        raise ConfigError(
            f"the Dask scheduler timeout must be a positive number of seconds, got {seconds!r}"
        )
    return float(seconds)


def _probe_scheduler(address: str, timeout: float) -> None:
    """Ask ``address`` who it is; return when a Dask scheduler answers within ``timeout`` s.

    ``distributed.Client(address, timeout=...)`` bounds only the TCP connect: a server that
    accepts and then never answers Dask's handshake holds it forever, and one that answers
    something else makes it raise whatever the bytes decode to. This asks for the identity
    (one ``identity`` message, the scheduler's reply names its type) under one deadline, in a
    thread of its own so that a running event loop of the caller is never in the way.

    Raises:
        ConfigError: Nothing answered in time, the connection failed, or the answer is not a
            Dask scheduler's.
    """
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from distributed.comm import CommClosedError, connect
    from distributed.security import Security

    async def identity() -> Any:
        # connect's own retries end first, so that a refused connection says so
        comm = await connect(
            address, timeout=0.8 * timeout, **Security().get_connection_args("client")
        )
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    async def bounded() -> Any:
        return await asyncio.wait_for(identity(), timeout)

    where = f"cannot reach the Dask scheduler {address}"
    unlike = "(is a Dask scheduler listening there?)"
    with ThreadPoolExecutor(1, thread_name_prefix="cbfsweep-probe") as pool:
        try:
            reply = pool.submit(asyncio.run, bounded()).result()
        except TimeoutError:
            raise ConfigError(f"{where}: no Dask answer within {timeout:g} s {unlike}") from None
        except CommClosedError:
            raise ConfigError(
                f"{where}: the connection closed without a Dask answer {unlike}"
            ) from None
        except OSError as exc:  # connect gave up: say why its last attempt failed
            root: BaseException = exc
            while root.__cause__ is not None or root.__context__ is not None:
                root = root.__cause__ or root.__context__  # type: ignore[assignment]
            why = getattr(root, "strerror", None) or ""
            raise ConfigError(
                f"{where}: no connection within {timeout:g} s{f' ({why})' if why else ''}"
            ) from None
        except Exception as exc:  # the bytes of another protocol, decoded as Dask's
            raise ConfigError(
                f"{where}: the answer is not Dask's ({type(exc).__name__}) {unlike}"
            ) from None
    kind = reply.get("type") if isinstance(reply, dict) else None
    if kind != "Scheduler":
        if isinstance(kind, str) and kind:
            raise ConfigError(f"{where}: it answered as a Dask {kind}, not a scheduler")
        raise ConfigError(f"{where}: the answer is not a Dask scheduler's {unlike}")


def dask_client(scheduler: Any, timeout: float = DEFAULT_SCHEDULER_TIMEOUT) -> tuple[Any, bool]:
    """(client, whether we created it) for a scheduler address, a Client, or the default.

    Call it before opening the database for writing: a missing ``--scheduler`` or an
    unreachable one is then refused before anything is written. An address is checked
    (:func:`check_scheduler_address`; an ``inproc://`` one of this process too), then asked
    whether it is a Dask scheduler, all within ``timeout`` seconds, before the client connects.

    Raises:
        ConfigError: dask is not installed, no scheduler was given and there is no current
            client, a malformed address or timeout, or no Dask scheduler answered at the
            address within ``timeout``.
    """
    try:
        import distributed
    except ImportError:
        raise ConfigError(
            "the dask backend needs the optional extra: pip install 'cbfsweep[dask]'"
        ) from None
    if isinstance(scheduler, distributed.Client):
        return scheduler, False
    if scheduler is None:
        try:
            return distributed.default_client(), False
        except ValueError:
            raise ConfigError(
                "the dask backend needs {scheduler} ADDRESS (e.g. tcp://host:8786)",
                field="scheduler",
            ) from None
    address = check_scheduler_address(str(scheduler), in_process=True)
    timeout = check_scheduler_timeout(timeout)
    if not address.startswith(f"{_IN_PROCESS_SCHEME}://"):
        _probe_scheduler(address, timeout)
    try:
        return distributed.Client(address, timeout=timeout), True
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler {address}: {exc}") from None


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
            (:func:`dask_client`).
    """

    jobs: int | None = None
    backend: str = "loky"
    scheduler: Any = None
    scheduler_timeout: float = DEFAULT_SCHEDULER_TIMEOUT


@dataclass(frozen=True)
class RunPlan:
    """Runs checked and identified, ready to :func:`execute`: what :func:`plan_runs` returns.

    Attributes:
        scenario: The experiment of every run.
        solver: The resolved QP path (never ``auto``).
        specs: The runs asked for, in order (duplicates kept).
        run_ids: Their run ids, in the same order.
        execution: Backend, scheduler and the effective ``jobs``.
    """

    scenario: Scenario
    solver: str
    specs: tuple[RunSpec, ...]
    run_ids: tuple[str, ...]
    execution: Execution

    @property
    def unique(self) -> dict[str, RunSpec]:
        """The distinct runs, by run id, in the order first asked for."""
        return dict(zip(self.run_ids, self.specs, strict=True))

    def with_scheduler(self, scheduler: Any) -> RunPlan:
        """The same plan run on ``scheduler`` (a ``distributed.Client`` made by the caller)."""
        return replace(self, execution=replace(self.execution, scheduler=scheduler))


def plan_runs(
    scenario: Scenario,
    specs: Sequence[RunSpec],
    solver: str = AUTO,
    *,
    execution: Execution = Execution(),
) -> RunPlan:
    """Check ``specs`` once and compute their run ids; nothing is simulated or written.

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
    )


@dataclass(frozen=True)
class NewSweep:
    """The ``sweeps`` row :func:`execute` records (or resumes) for its runs.

    Attributes:
        name: Grid name of the sweep.
        grid_json: What the sweep ran (None: the name and the plan's distinct specs).
        reuse_finished: When every run is stored and a finished sweep of the same grid_json,
            scenario and solver exists, write nothing and report that sweep (nothing to do).
    """

    name: str
    grid_json: str | None = None
    reuse_finished: bool = False

    def json_of(self, plan: RunPlan) -> str:
        if self.grid_json is not None:
            return self.grid_json
        return json.dumps(
            {"name": self.name, "specs": [[s.r_o, s.k1, s.k2] for s in plan.unique.values()]},
            separators=(",", ":"),
        )


@dataclass(frozen=True)
class Evaluation:
    """What :func:`execute` did.

    Attributes:
        sweep_id: The sweep the runs are attached to.
        rows: The stored ``runs`` row of every spec of the plan, in order.
        reused: Distinct runs already stored when the call started.
        simulated: Runs simulated by this call.
        nothing_to_do: The sweep was finished before and every run stored: nothing written.
    """

    sweep_id: int
    rows: list[dict[str, Any]]
    reused: int
    simulated: int
    nothing_to_do: bool = False


def execute(
    store: Store,
    plan: RunPlan,
    *,
    sweep: int | NewSweep,
    progress: ProgressCallback | None = None,
    commit_every: float = 2.0,
    batch_max: int = 64,
    retry_failed: bool = False,
) -> Evaluation:
    """Look up the stored runs of ``plan`` once, simulate the rest and store them.

    ``sweep``: the id of a ``sweeps`` row to attach the runs to (its caller finishes it), or
    the :class:`NewSweep` this call records, resumes and finishes. The rest of the arguments
    are those of :func:`evaluate`.
    """
    unique = plan.unique
    existing = store.existing_run_ids(unique, include_failed=not retry_failed)
    if isinstance(sweep, NewSweep):
        grid_json = sweep.json_of(plan)
        if sweep.reuse_finished and len(existing) == len(unique):
            previous = store.matching_sweep(grid_json, scenario_hash(plan.scenario), plan.solver)
            if previous is not None and previous[1] is not None:
                stored = store.runs_by_id(unique)
                rows = [stored[rid] for rid in plan.run_ids]
                return Evaluation(previous[0], rows, len(existing), 0, nothing_to_do=True)
        sweep_id = start_sweep(
            store,
            name=sweep.name,
            grid_json=grid_json,
            scenario=plan.scenario,
            solver=plan.solver,
            n_runs=len(unique),
            backend=plan.execution.backend,
            jobs=plan.execution.jobs or 1,
        )
    else:
        sweep_id = sweep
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
    writer = _BatchWriter(store, sweep_id, commit_every, batch_max)
    simulated = 0
    try:
        for task in _execute(todo, plan, key):
            for record in task:
                if record.status in ("failed", "diverged"):
                    logger.warning(
                        "run r_o=%g k1=%g k2=%g %s: %s",
                        record.spec.r_o,
                        record.spec.k1,
                        record.spec.k2,
                        record.status,
                        record.error,
                    )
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


def evaluate(
    store: Store,
    scenario: Scenario,
    specs: Sequence[RunSpec],
    solver: str = AUTO,
    *,
    jobs: int | None = None,
    backend: str = "loky",
    scheduler: Any = None,
    progress: ProgressCallback | None = None,
    sweep_id: int | None = None,
    commit_every: float = 2.0,
    batch_max: int = 64,
    name: str = "evaluate",
    retry_failed: bool = False,
) -> list[dict[str, Any]]:
    """The stored ``runs`` rows of ``specs``, simulating (and storing) those not stored yet.

    :func:`plan_runs` then :func:`execute`, for a caller that has no plan.

    Args:
        store: An open results database; this process is its writer.
        scenario: The experiment of every spec.
        specs: Runs to evaluate; duplicates are simulated once.
        solver: ``auto``, ``closed-form`` or a qpsolvers backend (resolved once, here).
        jobs: loky: worker processes (1 = in this process, -1 = all cores; default 1).
            dask: concurrent tasks (default -1 = every worker thread of the cluster).
        backend: ``loky`` or ``dask``.
        scheduler: dask: a scheduler address or a ``distributed.Client`` (default: the
            current client).
        progress: Called with a :class:`SweepProgress` at the start and after each run.
        sweep_id: The ``sweeps`` row to attach the runs to; None records a sweep named
            ``name`` for this call.
        commit_every: Longest wait [s] of a result before its batch is committed.
        batch_max: Largest batch (one transaction).
        name: Grid name of the sweep recorded when ``sweep_id`` is None.
        retry_failed: Simulate again the stored runs of status ``failed`` (a deterministic
            failure fails again; use it after fixing its cause).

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
    plan = plan_runs(scenario, specs, solver, execution=Execution(jobs, backend, scheduler))
    return execute(
        store,
        plan,
        sweep=NewSweep(name) if sweep_id is None else sweep_id,
        progress=progress,
        commit_every=commit_every,
        batch_max=batch_max,
        retry_failed=retry_failed,
    ).rows


def sweep_grid(
    store: Store,
    grid: Grid,
    plan: RunPlan,
    *,
    progress: ProgressCallback | None = None,
    commit_every: float = 2.0,
    retry_failed: bool = False,
) -> SweepSummary:
    """Run the runs of ``plan`` (``grid``'s specs) not stored yet, as the sweep of ``grid``.

    When every run is stored and the same sweep (grid, scenario, solver) finished before,
    nothing is simulated or written and ``nothing_to_do`` is True. ``retry_failed``: also
    simulate again the stored runs of status ``failed``.
    """
    started = time.perf_counter()
    result = execute(
        store,
        plan,
        sweep=NewSweep(grid.name, grid.to_json(), reuse_finished=True),
        progress=progress,
        commit_every=commit_every,
        retry_failed=retry_failed,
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
    jobs: int | None = None,
    backend: str = "loky",
    scheduler: Any = None,
    progress: ProgressCallback | None = None,
    commit_every: float = 2.0,
    retry_failed: bool = False,
) -> SweepSummary:
    """Run every run of ``grid`` not stored yet, recording (or resuming) its ``sweeps`` row.

    :func:`plan_runs` then :func:`sweep_grid`, for a caller that has no plan.
    """
    plan = plan_runs(scenario, grid.specs(), solver, execution=Execution(jobs, backend, scheduler))
    return sweep_grid(
        store, grid, plan, progress=progress, commit_every=commit_every, retry_failed=retry_failed
    )


__all__ = [
    "BACKENDS",
    "TASK_RUNS",
    "ClusterError",
    "Evaluation",
    "Execution",
    "NewSweep",
    "RunPlan",
    "SweepProgress",
    "SweepSummary",
    "check_specs",
    "dask_client",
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
