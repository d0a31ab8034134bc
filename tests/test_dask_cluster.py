"""A real Dask cluster that loses a worker, then the driver, in the middle of a sweep.

A ``dask scheduler`` and two ``dask worker`` processes (one thread each, no nanny: a killed
worker stays dead, so the sweep must finish on the one left) on 127.0.0.1, and ``cbfsweep run
--backend dask --scheduler ADDRESS`` on a 70-run grid (2 s runs), all as subprocesses, as users
run them (docs/distributed.md); only the reruns that check a resume run the same command in this
process. Every moment of an interruption is an event, never a guess of
the wall clock:

- the runs go out in batches of 18 (``task_chunks``: two per worker thread); the
  worker to be killed holds its first task (a ``--preload`` module wraps ``simulate_batch`` and
  ``simulate_one`` in that worker only) and says so in a file; once it holds and the driver has
  stored runs, it is killed with SIGKILL. The sweep cannot end before: the held runs are
  unfinished;
- the driver stores ``HELD`` runs, then holds in its store until it is killed with SIGKILL.

Every process is killed (its process group) when the module ends, passed or failed, and every
wait is bounded.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.results.store import Store, trajectory_dir

pytestmark = pytest.mark.slow
distributed = pytest.importorskip("distributed")

BIN = Path(sys.executable).parent
#: 2 radii × 5 × 7 gains, each run the default scenario cut to 2 s (a sixth of the steps, to
#: keep the three sweeps of 70 runs short; collided, stalled and good runs all occur: 16, 46
#: and 8).
GRID_TOML = """\
[grid]
name = "dask-fault"
r_o = [0.1, 0.3]
k1 = [1, 5, 10, 30, 60]
k2 = [1, 3, 10, 20, 40, 70, 100]

[scenario]
t_end = 2.0
t_move = 1.5
"""
N_RUNS = 70
#: Columns that depend on when, and in which sweep, a run was simulated.
VOLATILE = ["wall_time_s", "created_at", "sweep_id"]
WAIT_S = 240.0  # bound of every wait: far above what a loaded 2-core machine needs

#: ``dask worker --preload`` of the worker to be killed: it simulates HANG_AFTER tasks (batches
#: of runs, or single runs), then holds in the next one (bounded) and writes its runs to
#: HANG_FLAG (temporary name, rename).
HANG_PRELOAD = """
import json, os, time
from pathlib import Path
from cbfsweep.pipeline import sweep

_simulate_one = getattr(sweep.simulate_one, "unwrapped", sweep.simulate_one)
_simulate_batch = getattr(sweep.simulate_batch, "unwrapped", sweep.simulate_batch)
_started = 0

def _hold_after(specs):
    global _started
    _started += 1
    if _started > int(os.environ["HANG_AFTER"]):
        flag = Path(os.environ["HANG_FLAG"])
        flag.with_suffix(".tmp").write_text(json.dumps([[s.r_o, s.k1, s.k2] for s in specs]))
        flag.with_suffix(".tmp").rename(flag)
        time.sleep(300)  # bounded: the test kills this worker long before
        os._exit(4)

def simulate_one(scenario, solver, spec, *args, **kwargs):
    _hold_after([spec])
    return _simulate_one(scenario, solver, spec, *args, **kwargs)

def simulate_batch(scenario, solver, items, *args, **kwargs):
    _hold_after([spec for _, spec in items])
    return _simulate_batch(scenario, solver, items, *args, **kwargs)

simulate_one.unwrapped = _simulate_one
simulate_batch.unwrapped = _simulate_batch
sweep.simulate_one = simulate_one
sweep.simulate_batch = simulate_batch
"""

#: ``dask worker --preload``: the run κ1 = 30, κ2 = 1 kills its worker process (SIGKILL to itself),
#: as a run that crashes Pinocchio or exhausts memory would, alone or in a batch; each death is
#: a line in KILL_LOG.
KILL_PRELOAD = """
import os, signal
from cbfsweep.pipeline import sweep

_simulate_one = getattr(sweep.simulate_one, "unwrapped", sweep.simulate_one)
_simulate_batch = getattr(sweep.simulate_batch, "unwrapped", sweep.simulate_batch)

def _kill_at(specs):
    if any((spec.k1, spec.k2) == (30.0, 1.0) for spec in specs):
        with open(os.environ["KILL_LOG"], "a") as log:
            log.write(f"{os.getpid()}\\n")
        os.kill(os.getpid(), signal.SIGKILL)

def simulate_one(scenario, solver, spec, *args, **kwargs):
    _kill_at([spec])
    return _simulate_one(scenario, solver, spec, *args, **kwargs)

def simulate_batch(scenario, solver, items, *args, **kwargs):
    _kill_at([spec for _, spec in items])
    return _simulate_batch(scenario, solver, items, *args, **kwargs)

simulate_one.unwrapped = _simulate_one
simulate_batch.unwrapped = _simulate_batch
sweep.simulate_one = simulate_one
sweep.simulate_batch = simulate_batch
"""

#: A real ``cbfsweep run`` whose store writes HELD runs one by one, then holds (bounded) until
#: it is killed: the driver dies with exactly HELD runs stored, on any machine.
HOLDING_RUN = """
import os, sys, time
from pathlib import Path
from cbfsweep.results import store
from cbfsweep.cli import main

HELD, flag = int(os.environ["HELD"]), Path(os.environ["HELD_FLAG"])
write = store.Store.write_results
stored = 0

def write_then_hold(self, batch, sweep_id):
    global stored
    for record in batch:
        if stored == HELD:
            flag.write_text(str(stored))
            time.sleep(300)  # bounded: the test kills this process long before
            raise SystemExit("never killed")
        write(self, [record], sweep_id)
        stored += 1
    return len(batch)

store.Store.write_results = write_then_hold
sys.argv = ["cbfsweep", *sys.argv[1:]]
main()
"""


class Cluster:
    """A scheduler and workers on 127.0.0.1, each a process group of its own."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.scheduler_file = folder / "scheduler.json"
        self.processes: list[subprocess.Popen[bytes]] = []
        self.env = {**os.environ, "OMP_NUM_THREADS": "1"}
        self.address = ""
        self.victim: Any = None  # the worker to be killed
        self.flag = folder / "hanging.json"  # written by the victim when it holds a run

    def spawn(self, args: list[str], log: str, env: dict[str, str] | None = None) -> Any:
        with open(self.folder / log, "wb") as out:
            process = subprocess.Popen(
                args,
                stdout=out,
                stderr=subprocess.STDOUT,
                cwd=self.folder,
                start_new_session=True,
                env=env or self.env,
            )
        self.processes.append(process)
        return process

    def start_scheduler(self, env: dict[str, str] | None = None) -> None:
        self.spawn(
            [
                *(str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0"),
                *("--no-dashboard", "--scheduler-file", str(self.scheduler_file)),
                # should this test process itself be killed: the scheduler ends after 10 min
                # without work, and its workers with it (they do not outlive their scheduler)
                *("--idle-timeout", "600"),
            ],
            "scheduler.log",
            env=env,
        )
        wait_until(lambda: _address_in(self.scheduler_file), "the scheduler file")
        self.address = _address_in(self.scheduler_file)

    def start_worker(
        self, name: str, *extra: str, env: dict[str, str] | None = None, nanny: bool = False
    ) -> Any:
        return self.spawn(
            [
                *(str(BIN / "dask"), "worker", "--scheduler-file", str(self.scheduler_file)),
                *("--host", "127.0.0.1", "--nthreads", "1", "--nworkers", "1"),
                "--nanny" if nanny else "--no-nanny",
                *("--no-dashboard", "--name", name, "--local-directory", str(self.folder / name)),
                *extra,
            ],
            f"worker-{name}.log",
            env=env,
        )

    def wait_for_workers(self, n: int) -> None:
        with distributed.Client(self.address, timeout=30) as client:
            client.wait_for_workers(n, timeout=WAIT_S)

    def stop(self) -> None:
        for process in self.processes:
            kill_group(process)


def kill_group(process: subprocess.Popen[bytes]) -> None:
    """SIGKILL the process group of ``process`` (its own session) and reap it."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        process.wait(timeout=30)


def _address_in(scheduler_file: Path) -> str:
    try:
        return str(json.loads(scheduler_file.read_text())["address"])
    except (OSError, ValueError, KeyError):  # not written yet, or half written
        return ""


def wait_until(ready: Any, what: str, process: Any = None, limit_s: float = WAIT_S) -> None:
    """Poll ``ready()`` until true; fails after ``limit_s`` or when ``process`` has ended."""
    deadline = time.monotonic() + limit_s
    while not ready():
        if process is not None and process.poll() is not None:
            pytest.fail(f"waiting for {what}: the process ended (exit {process.returncode})")
        if time.monotonic() > deadline:
            pytest.fail(f"waiting for {what}: not within {limit_s:.0f} s")
        time.sleep(0.05)


def stored_rows(db: Path) -> int:
    """Runs committed in ``db`` so far, read-only (0 before the database exists)."""
    if not db.exists():
        return 0
    connection = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=10)
    try:
        return int(connection.execute("SELECT count(*) FROM runs").fetchone()[0])
    except sqlite3.OperationalError:  # the schema is not there yet
        return 0
    finally:
        connection.close()


def run_args(grid: Path, db: Path, address: str) -> list[str]:
    return [
        *("run", "--grid", str(grid), "--db", str(db)),
        *("--backend", "dask", "--scheduler", address, "--json"),
    ]


def stable(frame: pd.DataFrame) -> pd.DataFrame:
    return frame.drop(columns=VOLATILE).sort_values("run_id").reset_index(drop=True)


def assert_complete_and_equal(db: Path, reference: Path) -> None:
    """Every run once, rows (every metric and outcome) and trajectories equal to loky's."""
    with Store.open(db) as store, Store.open(reference) as whole:
        runs, expected = store.runs_frame(), whole.runs_frame()
        assert len(runs) == N_RUNS and runs["run_id"].is_unique
        pd.testing.assert_frame_equal(stable(runs), stable(expected))
        for run_id in expected["run_id"]:
            pd.testing.assert_frame_equal(store.trajectory(run_id), whole.trajectory(run_id))
        sweeps = store.sweeps_frame()
        assert len(sweeps) == 1 and sweeps.loc[0, "finished_at"] is not None
        assert sweeps.loc[0, "backend"] == "dask" and sweeps.loc[0, "n_stored"] == N_RUNS
    names = sorted(p.name for p in trajectory_dir(db).iterdir())
    assert names == sorted(f"{r}.parquet" for r in expected["run_id"])


@pytest.fixture(scope="module")
def grid_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("grid") / "dask_fault.toml"
    path.write_text(GRID_TOML)
    return path


@pytest.fixture(scope="module")
def reference(grid_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same grid on the default backend (loky, ``--jobs 1``: in this process, while the
    cluster's workers start on the other core), uninterrupted."""
    db = tmp_path_factory.mktemp("loky") / "loky.sqlite"
    result = CliRunner().invoke(app, ["run", "--grid", str(grid_file), "--db", str(db)])
    assert result.exit_code == 0, result.output
    with Store.open(db) as store:
        statuses = set(store.runs_frame()["status"])
    assert {"good", "collided", "stalled"} <= statuses  # the grid has every outcome
    return db


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    """A scheduler, a worker that stays and the worker to be killed (it holds its first task).

    Both workers import cbfsweep as they start (``--preload``), so that this overlaps the
    reference sweep; the tests wait for them.
    """
    the_cluster = Cluster(tmp_path_factory.mktemp("cluster"))
    try:
        the_cluster.start_scheduler()
        the_cluster.start_worker("steady", "--preload", "cbfsweep.pipeline.sweep")
        preload = the_cluster.folder / "hang_preload.py"
        preload.write_text(HANG_PRELOAD)
        hang_env = {**the_cluster.env, "HANG_AFTER": "0", "HANG_FLAG": str(the_cluster.flag)}
        the_cluster.victim = the_cluster.start_worker(
            "victim", "--preload", str(preload), env=hang_env
        )
        yield the_cluster
    finally:
        the_cluster.stop()


def test_a_worker_killed_mid_sweep_loses_no_run(
    cluster: Cluster, grid_file: Path, reference: Path, tmp_path: Path
) -> None:
    victim, flag = cluster.victim, cluster.flag
    cluster.wait_for_workers(2)
    db = tmp_path / "worker_killed.sqlite"
    out = tmp_path / "driver.json"
    with open(out, "wb") as stdout:
        driver = subprocess.Popen(
            [str(BIN / "cbfsweep"), *run_args(grid_file, db, cluster.address)],
            stdout=stdout,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
            env=cluster.env,
        )
    try:
        # the victim holds its first task (so the sweep cannot end) and runs are stored
        wait_until(lambda: flag.exists() and stored_rows(db) >= 1, "a held run", driver)
        at_kill = stored_rows(db)
        kill_group(victim)
        assert victim.returncode == -signal.SIGKILL
        driver.wait(timeout=WAIT_S)
    finally:
        kill_group(driver)
    assert driver.returncode == 0, (out.read_text(), driver.returncode)
    assert 1 <= at_kill < N_RUNS
    summary = json.loads(out.read_text())
    assert summary["simulated"] == N_RUNS and summary["failed"] == 0
    assert summary["reused"] == 0
    assert_complete_and_equal(db, reference)
    held = json.loads(flag.read_text())  # the runs the victim died in ran again elsewhere
    assert len(held) > 1  # a batch of runs, not a single run
    with Store.open(db) as store:
        runs = store.runs_frame()
    for r_o, k1, k2 in held:
        assert ((runs["r_o"] == r_o) & (runs["k1"] == k1) & (runs["k2"] == k2)).sum() == 1


def test_the_driver_killed_mid_sweep_resumes(
    cluster: Cluster, grid_file: Path, reference: Path, tmp_path: Path
) -> None:
    kill_group(cluster.victim)  # killed by the first test already, unless it ran alone
    cluster.start_worker("second", "--preload", "cbfsweep.pipeline.sweep")
    db = tmp_path / "driver_killed.sqlite"
    flag = tmp_path / "held"
    held = 10  # inside the first batch to arrive (18 runs)
    driver = subprocess.Popen(
        [sys.executable, "-c", HOLDING_RUN, *run_args(grid_file, db, cluster.address)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        env={**cluster.env, "HELD": str(held), "HELD_FLAG": str(flag)},
    )
    try:
        wait_until(flag.exists, f"{held} stored runs", driver)
    finally:
        kill_group(driver)  # kill -9 of the driver, its workers' tasks in flight
    assert stored_rows(db) == held

    # the same command again, in this process (a second start of the command line costs ~3 s)
    resumed = CliRunner().invoke(app, run_args(grid_file, db, cluster.address))
    assert resumed.exit_code == 0, resumed.output[-2000:]
    summary = json.loads(resumed.stdout)
    assert (summary["reused"], summary["simulated"]) == (held, N_RUNS - held)
    assert summary["failed"] == 0 and summary["total"] == N_RUNS
    assert_complete_and_equal(db, reference)


def test_a_run_that_kills_its_worker_is_stored_failed_and_the_sweep_goes_on(
    reference: Path, tmp_path: Path
) -> None:
    """allowed-failures 0 (the default is 3): the first death of a worker under a task makes it
    ``KilledWorker``. The 4 runs go out in one batch (``task_chunks`` for ``--jobs 1``): the
    batch dies once and is sent again as single runs; the crashing run dies
    again and is stored as ``failed``; the nanny restarts the worker and the other 3 runs are
    simulated, equal to loky's; the rerun has nothing to do."""
    grid = tmp_path / "killer.toml"
    grid.write_text(
        GRID_TOML.replace("k1 = [1, 5, 10, 30, 60]", "k1 = [10, 30]")
        .replace("k2 = [1, 3, 10, 20, 40, 70, 100]", "k2 = [1, 10]")
        .replace("r_o = [0.1, 0.3]", "r_o = [0.1]")
    )
    preload, kills = tmp_path / "kill_preload.py", tmp_path / "kills.txt"
    preload.write_text(KILL_PRELOAD)
    cluster = Cluster(tmp_path)
    try:
        cluster.start_scheduler(
            env={**cluster.env, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}
        )
        cluster.start_worker(
            "killed",
            "--preload",
            str(preload),
            env={**cluster.env, "KILL_LOG": str(kills)},
            nanny=True,
        )
        cluster.wait_for_workers(1)
        db = tmp_path / "killer.sqlite"
        # --jobs 1: one task in flight. A worker's death counts against every task it held,
        # queued ones too, so with more in flight the runs queued behind the killer would be
        # KilledWorker as well at allowed-failures 0 (measured with single-run tasks: 2 failed
        # of 4)
        command = [str(BIN / "cbfsweep"), *run_args(grid, db, cluster.address), "--jobs", "1"]
        first = subprocess.run(command, capture_output=True, timeout=WAIT_S, env=cluster.env)
        assert first.returncode == 0, first.stderr.decode()[-2000:]
        summary = json.loads(first.stdout)
        assert (summary["simulated"], summary["failed"]) == (4, 1)
        assert "failed: KilledWorker" in first.stderr.decode()
        assert "its runs go out one by one" in first.stderr.decode()
        # allowed-failures + 1 deaths under the batch, then as many under the run alone
        assert len(kills.read_text().split()) == 2
        again = CliRunner().invoke(app, command[1:])  # in this process: nothing to simulate
        assert again.exit_code == 0 and json.loads(again.stdout)["nothing_to_do"] is True
    finally:
        cluster.stop()
    with Store.open(db) as store, Store.open(reference) as whole:
        runs, expected = store.runs_frame(), whole.runs_frame()
    failed = runs[runs["status"] == "failed"]
    assert list(zip(failed["k1"], failed["k2"], strict=True)) == [(30.0, 1.0)]
    assert failed["error"].iloc[0].startswith("KilledWorker: Attempted to run task")
    assert "on 1 different workers" in failed["error"].iloc[0]
    simulated = runs[runs["status"] != "failed"]
    assert len(simulated) == 3
    same = expected[expected["run_id"].isin(simulated["run_id"])]
    assert simulated["error"].isna().all() and same["error"].isna().all()
    # (the column's dtype follows the failed row's text, so compare the rest)
    pd.testing.assert_frame_equal(
        stable(simulated).drop(columns="error"), stable(same).drop(columns="error")
    )
