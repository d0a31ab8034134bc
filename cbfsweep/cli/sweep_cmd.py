"""``cbfsweep run``: sweep a grid (or a family, or sampled plants) into a results database."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Any

import typer

from ..core.cbf import AUTO
from ..core.config import Scenario, load_scenario, read_toml, scenario_hash
from ..core.uncertainty import uncertainty_of_file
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
    SweepSummary,
    check_scheduler_address,
    dask_client,
    plan_runs,
    sweep_grid,
)
from ..results.store import STATUSES, Store
from .common import (
    MAX_COUNT,
    cli_errors,
    configure_logging,
    console,
    err_console,
    error_line,
    print_json,
    strict_float,
)
from .options import DEFAULT_DB, SweepDbOption, VerboseOption
from .sweep_progress import EXIT_INTERRUPTED, ProgressView, terminate_as_interrupt

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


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
    uncertainty = uncertainty_of_file(
        uncertainty_file,
        None if grid_arg in BUILTIN else grid_arg,
        needed_by="samples",
        missing=f"{grid_arg} has none",
    )
    return Samples(uncertainty, n, 0 if seed is None else seed)


def _scheduler_address(text: str) -> str:
    """``--scheduler``: a Dask scheduler address another process can reach, or one error line."""
    try:
        return check_scheduler_address(text)
    except ConfigError as exc:
        raise typer.BadParameter(error_line(exc)) from None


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
        view = ProgressView(err_console if json_out else console, the_grid, db, backend, n_jobs)
        with ExitStack() as stack:
            if backend == "dask":  # refused before the database is opened: nothing written
                client, own_client = dask_client(scheduler, timeout)
                if own_client:
                    stack.callback(client.close)
                plan = plan.with_scheduler(client)
            store = stack.enter_context(Store.create_or_open(db))
            stack.enter_context(terminate_as_interrupt())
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
    view = ProgressView(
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
        stack.enter_context(terminate_as_interrupt())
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


__all__ = ["run_command"]
