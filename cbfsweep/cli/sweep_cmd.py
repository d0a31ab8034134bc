"""``cbfsweep run | runs | export``: sweep a grid into a results database, list and export it."""

from __future__ import annotations

import datetime
import signal
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from types import FrameType
from typing import Annotated, Any

import pandas as pd
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from ..core.cbf import AUTO
from ..core.config import Scenario, load_scenario, read_toml, scenario_hash
from ..core.uncertainty import uncertainty_from_table
from ..exceptions import ConfigError
from ..pipeline.family import FamilyPlan, plan_family, sweep_family
from ..pipeline.grids import BUILTIN, Grid, load_grid
from ..pipeline.samples import MAX_SAMPLES, MAX_SEED, Samples, plan_samples
from ..pipeline.sweep import (
    BACKENDS,
    DEFAULT_SCHEDULER_TIMEOUT,
    Execution,
    RunPlan,
    Storing,
    SweepProgress,
    SweepSummary,
    check_scheduler_address,
    dask_client,
    plan_runs,
    sweep_grid,
)
from ..results.store import EXPORT_FORMATS, RUN_COLUMNS, STATUSES, Store
from .common import (
    MAX_COUNT,
    MAX_ROW_ID,
    ProgressLines,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    err_console,
    error_line,
    print_json,
    protects_arm,
    strict_float,
)
from .options import DEFAULT_DB, SweepDbOption, VerboseOption

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()

EXIT_INTERRUPTED = 130


def _grid_and_scenario(grid_arg: str, scenario_file: Path | None) -> tuple[Grid, Scenario]:
    """The grid, and the scenario from ``--scenario`` or the grid file's ``[scenario]``."""
    grid = load_grid(grid_arg)
    in_grid_file = grid_arg not in BUILTIN and "scenario" in read_toml(grid_arg)
    if in_grid_file and scenario_file is not None:
        raise ConfigError(
            f"{grid_arg} has a [scenario] table and --scenario {scenario_file} was given too; "
            "give the scenario in one place"
        )
    if in_grid_file:
        return grid, load_scenario(grid_arg)
    return grid, load_scenario(scenario_file)


def _samples(
    grid_arg: str, n: int | None, seed: int | None, uncertainty_file: Path | None
) -> Samples | None:
    """``--samples N --seed S [--uncertainty FILE]``: the samples to draw, or None."""
    if n is None:
        if seed is not None or uncertainty_file is not None:
            given = "--seed" if seed is not None else "--uncertainty"
            raise ConfigError(f"{given} needs --samples N (the number of sampled plants)")
        return None
    if uncertainty_file is not None:
        source, table = str(uncertainty_file), read_toml(uncertainty_file).get("uncertainty")
    elif grid_arg not in BUILTIN:
        source, table = grid_arg, read_toml(grid_arg).get("uncertainty")
    else:
        source, table = grid_arg, None
    if table is None:
        raise ConfigError(
            f"--samples needs an [uncertainty] table: {source} has none; give one with "
            "--uncertainty FILE (docs/uncertainty/ur10.toml is an example)"
        )
    return Samples(uncertainty_from_table(table, source=source), n, 0 if seed is None else seed)


def _scheduler_address(text: str) -> str:
    """``--scheduler``: a Dask scheduler address another process can reach, or one error line."""
    try:
        return check_scheduler_address(text)
    except ConfigError as exc:
        raise typer.BadParameter(error_line(exc)) from None


@contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM (``kill``, ``timeout``) stops a sweep like Ctrl-C: store what arrived, exit."""

    def interrupt(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class _ProgressView:
    """A sweep's progress: rate, ETA and counts of each outcome.

    On a terminal, a rich bar. On a pipe or a file, whole plain lines (:class:`ProgressLines`:
    one every few seconds, and the last), e.g. ``sweep: 120/1764 runs (6.8 %) in 0:00:17,
    7.1 runs/s, ETA 0:04:02; good 3, collided 2, stalled 1, failed 0``.
    """

    def __init__(self, target: Console, grid: Grid, db: Path, backend: str, jobs: int) -> None:
        self.target, self.grid, self.db, self.backend, self.jobs = target, grid, db, backend, jobs
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(bar_width=24),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[counts]}"),
            console=target,
            transient=False,
        )
        self.task: TaskID | None = None
        self.lines: ProgressLines | None = None
        self.started: float | None = None
        self.last: SweepProgress | None = None

    def __call__(self, state: SweepProgress) -> None:
        self.last = state
        if state.to_run == 0:  # every run is stored already: no bar to draw
            return
        if self.started is None:
            workers = (
                "in this process" if self.jobs == 1 else f"on {self.backend} (jobs={self.jobs})"
            )
            self.target.print(
                f"grid {self.grid.name}: {state.total} runs, {state.reused} already in "
                f"{self.db}, {state.to_run} to simulate {workers}"
            )
            self.started = time.monotonic()
            if self.target.is_terminal:
                self.progress.start()
                self.task = self.progress.add_task("sweep", total=state.to_run, rate="", counts="")
            else:
                self.lines = ProgressLines(self.target)
        elapsed = time.monotonic() - self.started
        if self.lines is not None:
            self.lines.show(_plain_line(state, elapsed), final=state.simulated == state.to_run)
            return
        assert self.task is not None
        rate = f"{state.simulated / elapsed:.1f} runs/s" if state.simulated and elapsed else ""
        counts = (
            f"[green]good {state.good}[/] [red]coll {state.collided}[/] "
            f"[yellow]stall {state.stalled}[/] [magenta]fail {state.failed}[/]"
        )
        self.progress.update(self.task, completed=state.simulated, rate=rate, counts=counts)

    def stop(self) -> None:
        if self.task is not None:
            self.progress.stop()

    def interrupted_line(self) -> str:
        """What an interrupted sweep says: how far it got, and how to resume."""
        stored = ""
        if self.last is not None:
            done = self.last.reused + self.last.simulated
            stored = f"{done} of {self.last.total} runs of grid {self.grid.name} stored; "
        return (
            f"interrupted: {stored}rerun the same command to resume "
            f"(runs already in {self.db} are not simulated again)"
        )


def _clock(seconds: float) -> str:
    """``0:04:02``: hours, minutes and seconds, like the bar's columns."""
    return str(datetime.timedelta(seconds=int(seconds)))


def _plain_line(state: SweepProgress, elapsed: float) -> str:
    """One progress line of a sweep for a pipe or a log file (``elapsed`` in seconds)."""
    done, to_run = state.simulated, state.to_run
    line = f"sweep: {done}/{to_run} runs ({100 * done / to_run:.1f} %) in {_clock(elapsed)}"
    if done and elapsed > 0:
        rate = done / elapsed
        line += f", {rate:.1f} runs/s"
        if done < to_run:
            line += f", ETA {_clock((to_run - done) / rate)}"
    return (
        f"{line}; good {state.good}, collided {state.collided}, stalled {state.stalled}, "
        f"failed {state.failed}"
    )


@app.command("run")
def run_command(
    grid: Annotated[
        str,
        typer.Option("--grid", help=f"{', '.join(BUILTIN)}, or a grid FILE.toml (docs/grids.md)."),
    ] = "paper",
    db: SweepDbOption = DEFAULT_DB,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs",
            "-j",
            max=MAX_COUNT,
            help="Worker processes (loky; default 1, -1 all cores) or Dask tasks.",
        ),
    ] = None,
    solver: Annotated[
        str, typer.Option("--solver", help="auto, closed-form, or a qpsolvers backend.")
    ] = AUTO,
    backend: Annotated[
        str, typer.Option("--backend", help=f"Execution backend: {' or '.join(BACKENDS)}.")
    ] = "loky",
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            parser=_scheduler_address,
            help="Dask scheduler address (required with --backend dask).",
        ),
    ] = None,
    scheduler_timeout: Annotated[
        float | None,
        typer.Option(
            "--scheduler-timeout",
            parser=strict_float,
            metavar="SECONDS",
            help=f"Seconds to wait for the Dask scheduler to answer "
            f"(default {DEFAULT_SCHEDULER_TIMEOUT:g}).",
        ),
    ] = None,
    scenario: Annotated[
        Path | None,
        typer.Option("--scenario", help="TOML file whose [scenario] overrides the defaults."),
    ] = None,
    retry_failed: Annotated[
        bool, typer.Option("--retry-failed", help="Simulate stored runs of status failed again.")
    ] = False,
    samples: Annotated[
        int | None,
        typer.Option(
            "--samples",
            min=1,
            max=MAX_SAMPLES,
            help="Also run every gain pair on N sampled plants, the same N for every pair "
            "(docs/scenario.md, Uncertainty).",
        ),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option("--seed", min=0, max=MAX_SEED, help="Seed of the sampled plants (default 0)."),
    ] = None,
    uncertainty: Annotated[
        Path | None,
        typer.Option(
            "--uncertainty",
            help="TOML file with an [uncertainty] table (default: the grid file's).",
        ),
    ] = None,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON object (progress goes to stderr).")
    ] = False,
    verbose: VerboseOption = False,
) -> None:
    """Simulate every run of a grid that the database lacks; rerun to resume or to check."""
    configure_logging(verbose)
    with cli_errors():
        if scheduler_timeout is not None and backend != "dask":
            raise ConfigError("--scheduler-timeout needs --backend dask")
        if scheduler_timeout is not None and not scheduler_timeout > 0:
            raise ConfigError(
                "--scheduler-timeout must be a positive number of seconds, "
                f"got {scheduler_timeout:g}"
            )
        timeout = DEFAULT_SCHEDULER_TIMEOUT if scheduler_timeout is None else scheduler_timeout
        execution = Execution(jobs, backend, scheduler, timeout)
        the_grid, the_scenario = _grid_and_scenario(grid, scenario)
        sampling = _samples(grid, samples, seed, uncertainty)
        if sampling is not None:
            family = plan_samples(the_grid, the_scenario, sampling, solver, execution=execution)
            _run_family(family, db, backend, scheduler, timeout, retry_failed, json_out)
            return
        if the_grid.scenario_axes:
            family = plan_family(the_grid, the_scenario, solver, execution=execution)
            _run_family(family, db, backend, scheduler, timeout, retry_failed, json_out)
            return
        plan = plan_runs(the_scenario, the_grid.specs(), solver, execution=execution)
        n_jobs = plan.execution.jobs or 1
        view = _ProgressView(err_console if json_out else console, the_grid, db, backend, n_jobs)
        with ExitStack() as stack:
            if backend == "dask":  # refused before the database is opened: nothing written
                client, own_client = dask_client(scheduler, timeout)
                if own_client:
                    stack.callback(client.close)
                plan = plan.with_scheduler(client)
            store = stack.enter_context(Store.create_or_open(db))
            stack.enter_context(_terminate_as_interrupt())
            try:
                summary = sweep_grid(
                    store, the_grid, plan, progress=view, storing=Storing(retry_failed=retry_failed)
                )
            except KeyboardInterrupt:
                view.stop()
                err_console.print(view.interrupted_line())
                raise typer.Exit(EXIT_INTERRUPTED) from None
            finally:
                view.stop()
    _print_sweep(summary, plan, the_grid, db, json_out)


def _run_family(
    family: FamilyPlan,
    db: Path,
    backend: str,
    scheduler: str | None,
    scheduler_timeout: float,
    retry_failed: bool,
    json_out: bool,
) -> None:
    """``run`` of a grid with scenario axes: every point, one progress bar for the family."""
    view = _ProgressView(
        err_console if json_out else console,
        family.grid,
        db,
        backend,
        family.execution.jobs or 1,
    )
    with ExitStack() as stack:
        if backend == "dask":  # refused before the database is opened: nothing written
            client, own_client = dask_client(scheduler, scheduler_timeout)
            if own_client:
                stack.callback(client.close)
            family = family.with_scheduler(client)
        store = stack.enter_context(Store.create_or_open(db))
        stack.enter_context(_terminate_as_interrupt())
        try:
            done = sweep_family(
                store, family, progress=view, storing=Storing(retry_failed=retry_failed)
            )
        except KeyboardInterrupt:
            view.stop()
            err_console.print(view.interrupted_line())
            raise typer.Exit(EXIT_INTERRUPTED) from None
        finally:
            view.stop()
    payload: dict[str, Any] = {
        "db": str(db),
        "solver": family.solver,
        "scenario_hash": done.scenario_hashes[0],
        **done.as_dict(),
    }
    tags = [tag for tag in family.samples if tag is not None]
    if tags:
        payload["samples"] = len({tag.index for tag in tags})
        payload["seed"] = tags[0].seed
    if json_out:
        print_json(payload)
        return
    summary = done.summary
    points = f"{len(done.sweep_ids)} scenario points"
    if tags:
        nominal = len(done.sweep_ids) - len(tags)
        points = (
            f"{nominal} nominal {'plant' if nominal == 1 else 'plants'} and "
            f"{payload['samples']} sampled {'plant' if payload['samples'] == 1 else 'plants'} "
            f"of seed {payload['seed']}"
        )
    counts = ", ".join(f"{status} {summary.counts.get(status, 0)}" for status in STATUSES)
    if summary.nothing_to_do:
        console.print(
            f"nothing to do: all {summary.total} runs of grid {family.grid.name} ({points}) "
            f"are already in {db}; {counts}"
        )
        return
    rate = f", {payload['runs_per_s']:.2f} runs/s" if summary.simulated else ""
    console.print(
        f"done: {summary.total} runs of grid {family.grid.name} ({points}, sweeps "
        f"{done.sweep_ids[0]}..{done.sweep_ids[-1]}) in {db} ({summary.simulated} simulated, "
        f"{summary.reused} reused) in {summary.wall_time_s:.1f} s{rate}; {counts}"
    )


def _print_sweep(
    summary: SweepSummary, plan: RunPlan, the_grid: Grid, db: Path, json_out: bool
) -> None:
    """The JSON object or the closing line of ``run``."""
    payload: dict[str, Any] = {
        "db": str(db),
        "solver": plan.solver,
        "scenario_hash": scenario_hash(plan.scenario),
        **summary.as_dict(),
    }
    if json_out:
        print_json(payload)
        return
    counts = ", ".join(f"{status} {summary.counts.get(status, 0)}" for status in STATUSES)
    if summary.nothing_to_do:
        console.print(
            f"nothing to do: all {summary.total} runs of grid {the_grid.name} are already in "
            f"{db} (sweep {summary.sweep_id}); {counts}"
        )
        return
    rate = f", {payload['runs_per_s']:.2f} runs/s" if summary.simulated else ""
    console.print(
        f"done: {summary.total} runs of grid {the_grid.name} in {db} (sweep {summary.sweep_id}; "
        f"{summary.simulated} simulated, {summary.reused} reused) in "
        f"{summary.wall_time_s:.1f} s{rate}; {counts}"
    )


def _json_rows(frame: pd.DataFrame) -> list[dict[str, Any]]:
    plain = frame.astype(object).where(frame.notna(), None)
    return list(plain.to_dict("records"))  # type: ignore[arg-type]


@app.command("runs")
def runs_command(
    db: SweepDbOption = DEFAULT_DB,
    r_o: Annotated[
        float | None, typer.Option("--r-o", parser=strict_float, help="Only this radius [m].")
    ] = None,
    status: Annotated[
        str | None, typer.Option("--status", help=f"Only this status: {', '.join(STATUSES)}.")
    ] = None,
    sweep: Annotated[
        int | None,
        typer.Option("--sweep", min=1, max=MAX_ROW_ID, help="Only the runs of this sweep id."),
    ] = None,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON object with every column.")
    ] = False,
    verbose: VerboseOption = False,
) -> None:
    """List the runs of a results database."""
    configure_logging(verbose)
    with cli_errors(), Store.open(db, read_only=True) as store:
        # a sampled sweep's runs also carry their sample and its plant
        frame = store.with_samples(store.runs_frame(r_o=r_o, status=status, sweep_id=sweep))
        arm = {key for key in frame["scenario_hash"].unique() if protects_arm(store.scenario(key))}
    if json_out:
        print_json({"db": str(db), "count": len(frame), "runs": _json_rows(frame)})
        return
    frame = frame.drop(columns=["plant"], errors="ignore")
    table = Table(show_header=True, header_style="bold")
    columns = [
        ("run_id", "run_id", "", "{}"),
        ("r_o", "r_o", "m", "{:g}"),
        ("k1", "κ1", "", "{:g}"),
        ("k2", "κ2", "", "{:g}"),
        ("status", "status", "", "{}"),
        ("min_clearance", "min_clearance", "m", "{:.4f}"),
        ("end_error", "end_error", "m", "{:.4f}"),
        ("ctrl_effort", "ctrl_effort", "N·m·s", "{:.1f}"),
        ("track_sep", "track_sep", "m·s", "{:.3f}"),
    ]
    # the arm's sphere clearance where a run's scenario protects the arm (else it is the end
    # effector's alone), the meshes' where it was computed
    if "min_clearance_arm" in frame:  # not in a database of schema version 1
        whole_arm = frame["scenario_hash"].isin(arm)
        frame = frame.assign(min_clearance_arm=frame["min_clearance_arm"].where(whole_arm))
    at = columns.index(("min_clearance", "min_clearance", "m", "{:.4f}")) + 1
    for name in ("min_clearance_arm", "min_clearance_mesh"):
        if name in frame and frame[name].notna().any():
            columns.insert(at, (name, name, "m", "{:.4f}"))
            at += 1
    # a family's features (docs/grids.md), and a sampled sweep's sample index
    features = [c for c in frame.columns if c not in RUN_COLUMNS]
    columns[2:2] = [(name, name, "", "{:g}") for name in features]
    for _, title, unit, _fmt in columns:
        table.add_column(escape(f"{title} [{unit}]" if unit else title), justify="right")
    for row in frame.itertuples(index=False):
        values = []
        for name, _, _, fmt in columns:
            value = getattr(row, name)
            values.append("" if pd.isna(value) else fmt.format(value))
        table.add_row(*values)
    console.print(table)
    console.print(f"{len(frame)} runs")


@app.command("export")
def export_command(
    out: Annotated[Path, typer.Option("--out", help="Output file: .parquet or .csv.")],
    db: SweepDbOption = DEFAULT_DB,
    run_id: Annotated[
        str | None, typer.Option("--run-id", help="Export this run's trajectory instead.")
    ] = None,
    r_o: Annotated[
        float | None, typer.Option("--r-o", parser=strict_float, help="Only this radius [m].")
    ] = None,
    status: Annotated[str | None, typer.Option("--status", help="Only this status.")] = None,
    sweep: Annotated[
        int | None,
        typer.Option("--sweep", min=1, max=MAX_ROW_ID, help="Only the runs of this sweep id."),
    ] = None,
    verbose: VerboseOption = False,
) -> None:
    """Export the runs table, or one run's trajectory (--run-id), to Parquet or CSV."""
    configure_logging(verbose)
    with cli_errors():
        if run_id is not None and (r_o is not None or status is not None or sweep is not None):
            raise ConfigError("--run-id exports one trajectory; --r-o/--status/--sweep filter runs")
        check_output_path(out, EXPORT_FORMATS, option="--out")
        with Store.open(db, read_only=True) as store:
            if run_id is not None:
                n = store.export_trajectory(run_id, out)
                what = f"trajectory of run {run_id} ({n} samples)"
            else:
                n = store.export_runs(out, r_o=r_o, status=status, sweep_id=sweep)
                what = f"{n} runs"
    console.print(f"wrote {what} to {out}")


__all__ = ["export_command", "run_command", "runs_command"]
