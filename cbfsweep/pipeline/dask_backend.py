"""Sweeps on a Dask cluster: the scheduler checked and asked, the client, the runs sent out.

The scheduler's address and timeout are checked when a run is planned
(:func:`check_scheduler_address`, :func:`check_scheduler_timeout`); :func:`dask_client`
asks the server whether it is a Dask scheduler within the timeout before it connects;
:func:`simulate_on_dask` sends the runs out in batches
(:func:`~cbfsweep.pipeline.worker.task_chunks`) and handles the cluster's faults: a batch that
kills its workers goes out again one run per task, and a lost scheduler or a worker that
cannot run a task is :class:`ClusterError`. See
``docs/distributed.md``.
"""

from __future__ import annotations

import logging
import math
import re
import uuid
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import CancelledError
from typing import Any

from ..core.config import RunSpec, Scenario
from ..exceptions import CbfsweepError, ConfigError
from ..results.store import RunRecord
from .worker import simulate_batch, simulate_one, task_chunks

logger = logging.getLogger(__name__)


class ClusterError(CbfsweepError):
    """The Dask scheduler was lost, or a worker could not run a task (docs/distributed.md).

    The runs that arrived before are stored; rerunning the same command resumes.
    """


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


def simulate_on_dask(
    todo: Sequence[tuple[str, RunSpec]],
    scenario: Scenario,
    solver: str,
    key: str,
    *,
    jobs: int | None,
    scheduler: Any,
    timeout: float,
    stamp: str | None = None,
) -> Iterator[list[RunRecord]]:
    """The records of ``todo`` (run id, spec) simulated on a Dask cluster, one list per
    finished task, in completion order.

    ``solver`` is resolved, ``key`` the scenario's key in the store, ``stamp`` the plan's run
    stamp; ``jobs``, ``scheduler`` and ``timeout`` are those of the plan's
    :class:`~cbfsweep.pipeline.plan.Execution` (:func:`dask_client`).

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

    client, own_client = dask_client(scheduler, timeout)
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
            future = client.submit(simulate_one, scenario, solver, spec, rid, key, None, stamp,
                                   key=f"simulate_one-{rid}-{token}")  # fmt: skip
        else:
            future = client.submit(
                simulate_batch, scenario, solver, chunk, key, None, stamp,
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
