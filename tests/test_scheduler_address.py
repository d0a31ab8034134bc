"""``run --scheduler`` and ``--scheduler-timeout``: a malformed address, a bad timeout and a
server that is not a Dask scheduler are each one line on stderr and exit code 2, within the
timeout, and no database is created (docs/distributed.md)."""

from __future__ import annotations

import contextlib
import io
import socket
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from cbfsweep.cli import main
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.sweep import (
    DEFAULT_SCHEDULER_TIMEOUT,
    check_scheduler_address,
    dask_client,
)

#: A generous bound on one refused command: imports, planning the smoke grid and a 1 s timeout.
#: Only a hang reaches it; nothing here measures how fast the refusal is.
HANG = 180.0


def bounded(call: Callable[[], Any], seconds: float = HANG) -> Any:
    """``call()`` in a thread; fails the test if it has not returned after ``seconds``."""
    out: dict[str, Any] = {}

    def target() -> None:
        try:
            out["value"] = call()
        except BaseException as exc:  # re-raised in the test's thread
            out["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"still waiting after {seconds:g} s"
    if "error" in out:
        raise out["error"]
    return out["value"]


def run_main(args: list[str]) -> tuple[int, str]:
    """(exit code, stderr) of the console script's ``main`` on ``args``, in this process."""
    err = io.StringIO()
    saved = sys.argv
    sys.argv = ["cbfsweep", *args]
    try:
        with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as exit_info:
            main()
    finally:
        sys.argv = saved
    code = exit_info.value.code
    return (code if isinstance(code, int) else 1), err.getvalue()


def refused(args: list[str], db: Path) -> str:
    """The one stderr line of ``cbfsweep run --grid smoke --db DB ARGS`` (exit code 2)."""
    code, err = bounded(lambda: run_main(["run", "--grid", "smoke", "--db", str(db), *args]))
    assert code == 2, (args, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cbfsweep: error: "), (args, err)
    assert not db.exists(), "a refused run created its database"
    return lines[0]


@pytest.mark.parametrize(
    ("address", "why"),
    [
        ("", "no port"),
        ("localhost", "no port"),
        ("tcp://", "no port"),
        ("tcp://head:", "no port"),
        ("file:///tmp/scheduler", "scheme 'file'"),
        ("inproc://x", "scheme 'inproc'"),
        ("inproc://192.0.2.2/10500/1", "scheme 'inproc'"),  # another process's: unreachable
        ("ws://head:8786", "scheme 'ws'"),
        ("tcp://head:0", "1 to 65535"),
        ("tcp://head:65536", "1 to 65535"),
        ("tcp://head:port", "1 to 65535"),
        ("tcp://head:8786/path", "1 to 65535"),
        (":8786", "no host"),
        ("tcp://a b:8786", "no host"),
    ],
)
def test_a_malformed_address_is_one_line(tmp_path: Path, address: str, why: str) -> None:
    line = refused(["--backend", "dask", "--scheduler", address], tmp_path / "x.sqlite")
    assert "--scheduler" in line and "tcp://HOST:PORT" in line and why in line
    assert repr(address) in line


@pytest.mark.parametrize(
    "address", ["tcp://127.0.0.1:8786", "tls://head.example:8786", "head:8786", "[::1]:8786"]
)
def test_well_formed_addresses_pass_the_check(address: str) -> None:
    assert check_scheduler_address(address) == address


def test_an_in_process_scheduler_is_for_library_callers_only() -> None:
    address = "inproc://192.0.2.2/10500/1"
    assert check_scheduler_address(address, in_process=True) == address
    with pytest.raises(ConfigError, match="scheme 'inproc'"):
        check_scheduler_address(address)


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "ten"])
def test_a_bad_timeout_is_one_line(tmp_path: Path, value: str) -> None:
    args = ["--backend", "dask", "--scheduler", "tcp://127.0.0.1:9", "--scheduler-timeout", value]
    line = refused(args, tmp_path / "x.sqlite")
    assert "--scheduler-timeout" in line and repr(value).strip("'") in line


def test_a_timeout_without_dask_is_refused(tmp_path: Path) -> None:
    line = refused(["--scheduler-timeout", "3"], tmp_path / "x.sqlite")
    assert line == "cbfsweep: error: --scheduler-timeout needs --backend dask"


@contextlib.contextmanager
def listener(answer: Callable[[socket.socket], None]) -> Iterator[str]:
    """A TCP server on 127.0.0.1 that is not Dask: ``answer(connection)`` for each client.

    Connections it leaves open are closed when the block ends, so nothing outlives the test.
    """
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    server.settimeout(0.2)
    stop = threading.Event()
    held: list[socket.socket] = []

    def serve() -> None:
        while not stop.is_set():
            try:
                connection, _ = server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            held.append(connection)
            answer(connection)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    finally:
        stop.set()
        thread.join(HANG)
        server.close()
        for connection in held:
            connection.close()


def silent(connection: socket.socket) -> None:
    """Accept and never answer (a Dask client's handshake read would wait forever)."""


def http(connection: socket.socket) -> None:
    """Answer as a web server does (Dask reads its first 8 bytes as a frame length)."""
    connection.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")


def hang_up(connection: socket.socket) -> None:
    connection.close()


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (silent, "no Dask answer within 1 s (is a Dask scheduler listening there?)"),
        (http, "the answer is not Dask's"),
        (hang_up, "the connection closed without a Dask answer"),
    ],
)
def test_a_server_that_is_not_dask_fails_in_one_line(
    tmp_path: Path, answer: Callable[[socket.socket], None], message: str
) -> None:
    pytest.importorskip("distributed")
    with listener(answer) as address:
        args = ["--backend", "dask", "--scheduler", address, "--scheduler-timeout", "1"]
        line = refused(args, tmp_path / "x.sqlite")
    assert line.startswith(f"cbfsweep: error: cannot reach the Dask scheduler {address}: ")
    assert message in line


def test_a_refused_connection_says_so() -> None:
    pytest.importorskip("distributed")
    with socket.socket() as probe:  # a port nothing listens on: bound, never listening
        probe.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{probe.getsockname()[1]}"
        with pytest.raises(ConfigError) as caught:
            bounded(lambda: dask_client(address, 1.0))
    # The reason is that of connect's last attempt; on a loaded machine the timeout can end
    # the attempts before one is refused, and the line then gives no reason.
    assert str(caught.value) in (
        f"cannot reach the Dask scheduler {address}: no connection within 1 s (Connection refused)",
        f"cannot reach the Dask scheduler {address}: no connection within 1 s",
    )


def test_a_dask_scheduler_is_accepted_and_a_worker_is_not() -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        client, own = bounded(lambda: dask_client(cluster.scheduler_address, 5.0))
        try:
            assert own and sum(client.nthreads().values()) == 1
        finally:
            client.close()
        (worker,) = cluster.workers.values()
        with pytest.raises(ConfigError, match="answered as a Dask Worker, not a scheduler"):
            bounded(lambda: dask_client(worker.address, 5.0))


def test_the_default_timeout_is_documented() -> None:
    page = (Path(__file__).resolve().parent.parent / "docs" / "distributed.md").read_text()
    assert f"`--scheduler-timeout` (default {DEFAULT_SCHEDULER_TIMEOUT:g} s)" in page
