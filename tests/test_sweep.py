"""The sweep engine end to end: CLI, resume after kill -9, determinism, failures, refusals, Dask.

Slow-ish (real simulations, ~1 min in all): the smoke grid on the default scenario for the CLI
and kill tests, a 3 s scenario where only bookkeeping matters.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.core.robot import ur10_urdf_path
from cbfsweep.core.simulate import Simulator
from cbfsweep.pipeline.grids import BUILTIN
from cbfsweep.pipeline.sweep import Execution, Storing, SweepProgress, effective_jobs, evaluate
from cbfsweep.results.store import Store, trajectory_dir

pytestmark = pytest.mark.slow

runner = CliRunner()
SHORT = Scenario(t_end=3.0, t_move=2.5)
SMOKE = BUILTIN["smoke"]
VOLATILE = ["wall_time_s", "created_at", "sweep_id"]


def stable(frame: pd.DataFrame) -> pd.DataFrame:
    """A runs frame without the columns that depend on when and by which sweep it ran."""
    return frame.drop(columns=VOLATILE).sort_values("run_id").reset_index(drop=True)


def stable_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in row.items() if k not in VOLATILE} for row in rows]


def rows_equal(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> bool:
    # NaN != NaN, so compare through pandas
    pd.testing.assert_frame_equal(pd.DataFrame(stable_rows(a)), pd.DataFrame(stable_rows(b)))
    return True


def snapshot(db: Path) -> tuple[bytes, list[str]]:
    folder = trajectory_dir(db)
    files = sorted(p.name for p in folder.iterdir()) if folder.exists() else []
    return db.read_bytes(), files


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke sweep, uninterrupted, through the CLI with 2 workers."""
    db = tmp_path_factory.mktemp("ref") / "smoke.sqlite"
    result = runner.invoke(app, ["run", "--grid", "smoke", "--db", str(db), "--jobs", "2"])
    assert result.exit_code == 0, result.output
    assert "done: 18 runs of grid smoke" in result.stdout
    return db


@pytest.fixture(scope="module")
def short_serial(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    """The smoke grid on the 3 s scenario, in this process (jobs=1)."""
    db = tmp_path_factory.mktemp("short") / "serial.sqlite"
    with Store.create_or_open(db) as store:
        return evaluate(store, SHORT, SMOKE.specs(), execution=Execution(jobs=1))


def test_smoke_sweep_has_every_outcome_at_every_radius(reference: Path):
    with Store.open(reference) as store:
        runs = store.runs_frame()
        assert len(runs) == 18 and runs["run_id"].is_unique
        for r_o, group in runs.groupby("r_o"):
            assert {"good", "collided", "stalled"} <= set(group["status"]), r_o
        assert (runs["status"] == "good").eq(runs["good_run"]).all()
        # every row has its trajectory, 1200 samples of a 12 s run, ≤ 100 kB each
        for run_id in runs["run_id"]:
            path = store.trajectory_path(run_id)
            assert path.stat().st_size <= 100_000, (run_id, path.stat().st_size)
            trajectory = store.trajectory(run_id)
            assert trajectory.shape == (1200, 32)
            row = runs.set_index("run_id").loc[run_id]
            assert trajectory["h"].min() == pytest.approx(row["min_h"], abs=2e-3)
        sweeps = store.sweeps_frame()
        assert len(sweeps) == 1 and sweeps.loc[0, "finished_at"] is not None
        assert sweeps.loc[0, "n_stored"] == 18


def test_cli_json_runs_and_export(reference: Path, tmp_path: Path):
    listed = runner.invoke(app, ["runs", "--db", str(reference), "--status", "good", "--json"])
    assert listed.exit_code == 0, listed.output
    payload = json.loads(listed.stdout)
    assert payload["count"] == len(payload["runs"]) > 0
    assert all(r["status"] == "good" and r["good_run"] is True for r in payload["runs"])
    table = runner.invoke(app, ["runs", "--db", str(reference), "--r-o", "0.1"])
    assert table.exit_code == 0 and "9 runs" in table.stdout
    out = tmp_path / "runs.parquet"
    exported = runner.invoke(app, ["export", "--db", str(reference), "--out", str(out)])
    assert exported.exit_code == 0, exported.output
    assert len(pd.read_parquet(out)) == 18
    run_id = payload["runs"][0]["run_id"]
    traj = tmp_path / "traj.csv"
    one = runner.invoke(
        app, ["export", "--db", str(reference), "--run-id", run_id, "--out", str(traj)]
    )
    assert one.exit_code == 0, one.output
    assert pd.read_csv(traj).shape == (1200, 32)


def test_second_identical_command_does_nothing_and_says_so(reference: Path):
    before = snapshot(reference)
    result = runner.invoke(
        app, ["run", "--grid", "smoke", "--db", str(reference), "--jobs", "2", "--json"]
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["nothing_to_do"] is True and payload["simulated"] == 0
    assert payload["reused"] == payload["total"] == 18
    text = runner.invoke(app, ["run", "--grid", "smoke", "--db", str(reference)])
    assert "nothing to do: all 18 runs" in text.stdout
    assert snapshot(reference) == before


def _count_rows(db: Path) -> int:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as connection:
        (n,) = connection.execute("SELECT count(*) FROM runs").fetchone()
    connection.close()
    return int(n)


#: A real ``cbfsweep run`` whose parent stores the first HELD runs one by one, then holds (bounded)
#: until it is killed: the interruption falls at the same point on any machine, fast or slow.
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
            time.sleep(120)  # bounded: the test kills this process long before
            raise SystemExit("never killed")
        write(self, [record], sweep_id)
        stored += 1
    return len(batch)

store.Store.write_results = write_then_hold
sys.argv = ["cbfsweep", *sys.argv[1:]]
main()
"""


def start_held_run(db: Path, held: int, flag: Path, jobs: int = 2) -> subprocess.Popen[bytes]:
    """Start ``cbfsweep run --grid smoke`` that stores ``held`` runs, then holds."""
    command = ["run", "--grid", "smoke", "--db", str(db), "--jobs", str(jobs)]
    return subprocess.Popen(
        [sys.executable, "-c", HOLDING_RUN, *command],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        env={**os.environ, "OMP_NUM_THREADS": "1", "HELD": str(held), "HELD_FLAG": str(flag)},
    )


def wait_for(flag: Path, process: subprocess.Popen[bytes], limit_s: float = 180.0) -> None:
    """Wait until ``flag`` exists (the run is held); bounded, and fails if the run ended."""
    deadline = time.monotonic() + limit_s
    while not flag.exists():
        assert process.poll() is None, f"the held run ended early (exit {process.returncode})"
        assert time.monotonic() < deadline, "the held run never reached its hold point"
        time.sleep(0.05)


def test_resume_after_kill_9_gives_the_uninterrupted_result(reference: Path, tmp_path: Path):
    db = tmp_path / "killed.sqlite"
    held = 5
    process = start_held_run(db, held, tmp_path / "held")
    try:
        wait_for(tmp_path / "held", process)
    finally:
        os.killpg(process.pid, signal.SIGKILL)  # the sweep and its loky workers
        process.wait()
    assert _count_rows(db) == held

    result = runner.invoke(app, ["run", "--grid", "smoke", "--db", str(db), "--jobs", "1"])
    assert result.exit_code == 0, result.output
    assert f"{18 - held} simulated, {held} reused" in result.stdout

    with Store.open(db) as resumed, Store.open(reference) as whole:
        again, expected = resumed.runs_frame(), whole.runs_frame()
        assert len(again) == 18 and again["run_id"].is_unique  # none missing, none duplicated
        pd.testing.assert_frame_equal(stable(again), stable(expected))
        for run_id in expected["run_id"]:
            pd.testing.assert_frame_equal(resumed.trajectory(run_id), whole.trajectory(run_id))
        sweeps = resumed.sweeps_frame()
        assert len(sweeps) == 1 and sweeps.loc[0, "finished_at"] is not None
    names = [p.name for p in trajectory_dir(db).iterdir()]
    assert sorted(names) == sorted(f"{r}.parquet" for r in expected["run_id"])


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie does not)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in status


def _children(pid: int) -> list[int]:
    """The pids whose parent is ``pid``."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_workers_end_soon_after_their_parent_is_killed(tmp_path: Path):
    db = tmp_path / "orphans.sqlite"
    process = start_held_run(db, 3, tmp_path / "held")
    try:
        wait_for(tmp_path / "held", process)
        workers = _children(process.pid)
        assert len(workers) >= 2, workers  # two loky workers (and loky's resource trackers)
        os.kill(process.pid, signal.SIGKILL)  # the parent only: its workers are orphaned
        process.wait()
        deadline = time.monotonic() + 15.0  # the promise: gone within 15 s
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = [pid for pid in workers if _alive(pid)]
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
    assert not left, f"processes of the killed sweep still alive after 15 s: {left}"


def test_jobs_above_the_core_count_are_clamped(caplog: pytest.LogCaptureFixture):
    cores = os.cpu_count() or 1
    with caplog.at_level("WARNING", logger="cbfsweep"):
        assert effective_jobs("loky", 1000) == cores
    assert f"more than the {cores} cores" in caplog.text
    assert effective_jobs("loky", cores) == cores and effective_jobs("dask", 1000) == 1000


def test_jobs_1_and_2_give_identical_rows(short_serial: list[dict[str, Any]], tmp_path: Path):
    states: list[SweepProgress] = []
    with Store.create_or_open(tmp_path / "parallel.sqlite") as store:
        parallel = evaluate(
            store, SHORT, SMOKE.specs(), execution=Execution(jobs=2), progress=states.append
        )
    assert rows_equal(parallel, short_serial)
    assert [r["r_o"] for r in parallel] == [s.r_o for s in SMOKE.specs()]  # in spec order
    assert states[0].simulated == 0 and states[-1].simulated == states[-1].to_run == 18
    assert sum(states[-1].counts.values()) == 18
    assert [s.simulated for s in states] == list(range(19))


@pytest.mark.parametrize("runs, jobs", [(1, 1), (7, 1), (200, 1), (7, 2), (18, 2), (1764, 2)])
def test_tasks_partition_the_runs_in_order(runs: int, jobs: int):
    """task_chunks cuts the runs into tasks of at most TASK_RUNS, in the order asked for,
    each run once; with several workers, at least two tasks per worker when there are enough."""
    from cbfsweep.pipeline.sweep import TASK_RUNS, task_chunks

    todo = [(f"id{i}", RunSpec(0.2, 1.0 + i, 1.0)) for i in range(runs)]
    chunks = task_chunks(todo, jobs)
    assert [item for chunk in chunks for item in chunk] == todo
    assert all(1 <= len(chunk) <= TASK_RUNS for chunk in chunks)
    if jobs > 1 and runs >= 2 * jobs:
        assert len(chunks) >= 2 * jobs


def test_evaluate_reuses_stored_runs_and_returns_every_spec(tmp_path: Path, monkeypatch):
    db = tmp_path / "reuse.sqlite"
    specs = SMOKE.specs()
    with Store.create_or_open(db) as store:
        first = evaluate(store, SHORT, specs[:4], execution=Execution(jobs=1))

        def refuse(self: Simulator, items: list[tuple[str, RunSpec]], **kwargs: Any) -> None:
            raise AssertionError(f"re-simulated {items}")

        monkeypatch.setattr(Simulator, "run_planned", refuse)
        states: list[SweepProgress] = []
        again = evaluate(store, SHORT, [specs[2], specs[0], specs[2]], progress=states.append)
        assert states[-1].to_run == 0 and states[-1].reused == 2
        expected = [first[2]["run_id"], first[0]["run_id"], first[2]["run_id"]]
        assert [r["run_id"] for r in again] == expected
        assert len(store.runs_frame()) == 4


def test_a_failing_run_is_recorded_and_the_sweep_completes(tmp_path: Path, monkeypatch):
    real_run = Simulator.run_planned
    broken = RunSpec(0.1, 30.0, 100.0)
    blown = RunSpec(0.3, 10.0, 10.0)

    def run(self: Simulator, items: list[tuple[str, RunSpec]]):  # type: ignore[no-untyped-def]
        specs = [spec for _, spec in items]
        if broken in specs:  # the batch raises: the sweep simulates its runs one by one
            raise RuntimeError("injected failure")
        results = real_run(self, items)
        for i, (spec, result) in enumerate(zip(specs, results, strict=True)):
            if spec == blown:
                metrics = dataclasses.replace(result.metrics, finite=False, good_run=False)
                results[i] = dataclasses.replace(result, metrics=metrics)
        return results

    monkeypatch.setattr(Simulator, "run_planned", run)
    db = tmp_path / "failing.sqlite"
    with Store.create_or_open(db) as store:
        rows = {(r["r_o"], r["k1"], r["k2"]): r for r in evaluate(store, SHORT, SMOKE.specs())}
        assert len(rows) == 18
        failed = rows[(0.1, 30.0, 100.0)]
        assert failed["status"] == "failed" and "RuntimeError: injected failure" in failed["error"]
        assert failed["good_run"] is False and np.isnan(failed["ctrl_effort"])
        diverged = rows[(0.3, 10.0, 10.0)]
        assert diverged["status"] == "diverged" and "non-finite" in diverged["error"]
        assert sum(r["status"] not in ("failed", "diverged") for r in rows.values()) == 16
        assert store.sweeps_frame().loc[0, "finished_at"] is not None
        monkeypatch.setattr(Simulator, "run_planned", real_run)
        kept = evaluate(store, SHORT, [broken])
        assert kept[0]["status"] == "failed"  # a stored failure is not retried by default
        retried = evaluate(store, SHORT, [broken], storing=Storing(retry_failed=True))
        assert retried[0]["status"] not in ("failed", "diverged") and retried[0]["error"] is None


def _grid_file(tmp_path: Path, name: str, body: str) -> str:
    path = tmp_path / name
    path.write_text(body)
    return str(path)


def _panda_grid(tmp_path: Path) -> str:
    """A 1-run grid file on the Panda (9 joints with its fingers), 2 s long."""
    urdf = ur10_urdf_path().parents[2] / "panda_description" / "urdf" / "panda.urdf"
    q0 = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, 0.0, 0.0]
    return _grid_file(
        tmp_path,
        "panda.toml",
        f"[grid]\nr_o=[0.1]\nk1=[1]\nk2=[1]\n[scenario]\nurdf='{urdf}'\n"
        f"frame='panda_hand'\nq0={q0}\nt_end=2.0\nt_move=1.5\n",
    )


def test_invalid_input_is_refused_before_any_run_db_untouched(reference: Path, tmp_path: Path):
    fresh = tmp_path / "never.sqlite"
    cases = [
        (
            [
                "--grid",
                _grid_file(tmp_path, "far.toml", "[grid]\nr_o=[0.1, 2.5]\nk1=[1]\nk2=[1]\n"),
            ],
            "contains the start pose",
        ),
        (
            ["--grid", _grid_file(tmp_path, "neg.toml", "[grid]\nr_o=[0.1]\nk1=[-1]\nk2=[1]\n")],
            "positive and finite",
        ),
        (
            [
                "--grid",
                _grid_file(
                    tmp_path, "sc.toml", "[grid]\nr_o=[0.1]\nk1=[1]\nk2=[1]\n[scenario]\nkp=-3.0\n"
                ),
            ],
            "kp must be positive",
        ),
        (
            [
                "--grid",
                _grid_file(
                    tmp_path,
                    "key.toml",
                    "[grid]\nr_o=[0.1]\nk1=[1]\nk2=[1]\n[scenario]\nkappa=3.0\n",
                ),
            ],
            "unknown scenario key",
        ),
        (["--grid", "nonsense"], "unknown grid"),
        (["--grid", "smoke", "--solver", "nope"], "unknown or uninstalled QP solver"),
        (["--grid", "smoke", "--jobs", "0"], "jobs must be"),
        (["--grid", "smoke", "--scheduler", "tcp://x:1"], "--scheduler needs --backend dask"),
        (["--grid", "smoke", "--backend", "ray"], "backend must be one of"),
        (["--grid", "smoke", "--backend", "dask"], "needs --scheduler"),
        (["--grid", "smoke", "--backend", "dask", "--scheduler", "tcp://127.0.0.1:9"], "reach"),
    ]
    before = snapshot(reference)
    for args, message in cases:
        for db in (reference, fresh):
            result = runner.invoke(app, ["run", "--db", str(db), *args])
            assert result.exit_code == 2, (args, result.output)
            lines = result.stderr.strip().splitlines()
            assert len(lines) == 1 and message in lines[0], (args, lines)
            assert "Traceback" not in result.output
    assert snapshot(reference) == before
    assert not fresh.exists() and not trajectory_dir(fresh).exists()


def test_foreign_and_wrong_schema_databases_are_refused(tmp_path: Path):
    other = tmp_path / "other.sqlite"
    with sqlite3.connect(other) as connection:
        connection.execute("CREATE TABLE runs (run_id TEXT)")
    connection.close()
    text = tmp_path / "notes.sqlite"
    text.write_text("not a database")
    future = tmp_path / "future.sqlite"
    with Store.create_or_open(future) as store:
        store.connection.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    for db, message in [
        (other, "not a cbfsweep results database"),
        (text, "not an SQLite database"),
        (future, "schema version 99"),
    ]:
        before = db.read_bytes()
        for args in (["run", "--grid", "smoke"], ["runs"], ["export", "--out", "x.csv"]):
            result = runner.invoke(app, [*args, "--db", str(db)])
            assert result.exit_code == 2, result.output
            assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
        assert db.read_bytes() == before
    missing = runner.invoke(app, ["runs", "--db", str(tmp_path / "missing.sqlite")])
    assert missing.exit_code == 2 and "no such database" in missing.stderr


def test_dask_local_cluster_gives_the_same_rows_as_loky(
    short_serial: list[dict[str, Any]], tmp_path: Path
):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        Store.create_or_open(tmp_path / "dask.sqlite") as store,
    ):
        rows = evaluate(
            store,
            SHORT,
            SMOKE.specs(),
            execution=Execution(backend="dask", scheduler=cluster.scheduler_address),
        )
        assert store.sweeps_frame().loc[0, "backend"] == "dask"
    assert rows_equal(rows, short_serial)


def test_a_run_is_prepared_once(tmp_path: Path, monkeypatch):
    """One `cbfsweep run`: the specs checked, jobs resolved, stored ids looked up and the
    sweep row started once each (plan_runs, then execute)."""
    from cbfsweep.pipeline import sweep

    calls: dict[str, int] = {}

    def counted(owner: Any, name: str) -> None:
        original = getattr(owner, name)

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            calls[name] = calls.get(name, 0) + 1
            return original(*args, **kwargs)

        monkeypatch.setattr(owner, name, wrapper)

    for name in ("check_specs", "effective_jobs", "start_sweep"):
        counted(sweep, name)
    counted(Store, "existing_run_ids")
    db = tmp_path / "once.sqlite"
    grid = tmp_path / "grid.toml"
    grid.write_text(
        '[grid]\nname = "once"\nr_o = [0.2]\nk1 = [10.0]\nk2 = [10.0, 20.0]\n'
        "[scenario]\nt_end = 3.0\nt_move = 2.5\n"
    )
    result = runner.invoke(app, ["run", "--grid", str(grid), "--db", str(db)])
    assert result.exit_code == 0, result.output
    assert calls == {"check_specs": 1, "effective_jobs": 1, "start_sweep": 1, "existing_run_ids": 1}
    calls.clear()
    again = runner.invoke(app, ["run", "--grid", str(grid), "--db", str(db)])
    assert "nothing to do" in again.stdout
    assert calls == {"check_specs": 1, "effective_jobs": 1, "existing_run_ids": 1}


def test_a_plan_is_immutable_and_carries_the_resolved_settings():
    from cbfsweep.pipeline.sweep import Execution, plan_runs

    specs = [RunSpec(0.2, 10.0, 10.0), RunSpec(0.2, 10.0, 10.0), RunSpec(0.2, 20.0, 10.0)]
    plan = plan_runs(SHORT, specs, execution=Execution(jobs=None, backend="loky"))
    assert plan.solver != "auto" and plan.execution.jobs == 1
    assert len(plan.run_ids) == 3 and len(plan.unique) == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.solver = "x"  # type: ignore[misc]


def test_a_finished_task_is_stored_while_the_next_one_is_still_running(tmp_path: Path, monkeypatch):
    """The runs of a task of several runs are committed when the task ends, not only when the
    next record arrives: a task that runs long (or that a lost worker holds) must not keep
    the runs before it out of the database. The second task here looks at the database from
    another connection before it ends."""
    from cbfsweep.pipeline import sweep as sweep_module
    from cbfsweep.results.records import RunRecord

    db = tmp_path / "tasks.sqlite"
    specs = [RunSpec(0.2, 1.0 + i, 1.0) for i in range(3)]
    seen: list[int] = []

    def tasks(todo, plan, key):
        first = [RunRecord.failed(rid, key, plan.solver, spec, "x") for rid, spec in todo[:2]]
        yield first
        reader = sqlite3.connect(f"file:{db}?mode=ro", uri=True)  # another connection
        try:  # the first task's runs are committed already
            seen.append(int(reader.execute("SELECT count(*) FROM runs").fetchone()[0]))
        finally:
            reader.close()
        yield [RunRecord.failed(rid, key, plan.solver, spec, "x") for rid, spec in todo[2:]]

    monkeypatch.setattr(sweep_module, "_execute", tasks)
    with Store.create_or_open(db) as store:
        rows = evaluate(store, SHORT, specs, storing=Storing(commit_every=3600.0))
    assert seen == [2] and len(rows) == 3
