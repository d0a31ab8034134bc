"""A sweep's progress as ``cbfsweep run`` shows it (a rich bar on a terminal, whole lines on a
pipe), and SIGTERM taken as Ctrl-C, so that an interrupted sweep stores what arrived."""

from __future__ import annotations

import datetime
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from ..pipeline.grids import Grid
from ..pipeline.sweep import SweepProgress
from .common import ProgressLines

#: The exit code of a sweep stopped by Ctrl-C or SIGTERM (128 + SIGINT).
EXIT_INTERRUPTED = 130


@contextmanager
def terminate_as_interrupt() -> Iterator[None]:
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


class ProgressView:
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
            self.lines.show(plain_line(state, elapsed), final=state.simulated == state.to_run)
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


def clock(seconds: float) -> str:
    """``0:04:02``: hours, minutes and seconds, like the bar's columns."""
    return str(datetime.timedelta(seconds=int(seconds)))


#: The share of a sweep's runs done before a progress line gives an ETA: the first runs carry
#: the start of the workers and the loading of the kernel (a paper sweep's first run, 6 s of
#: its 50, would promise three hours).
ETA_AFTER = 0.01


def plain_line(state: SweepProgress, elapsed: float) -> str:
    """One progress line of a sweep for a pipe or a log file (``elapsed`` in seconds); its
    ETA once :data:`ETA_AFTER` of the runs (and at least two) are done."""
    done, to_run = state.simulated, state.to_run
    line = f"sweep: {done}/{to_run} runs ({100 * done / to_run:.1f} %) in {clock(elapsed)}"
    if done and elapsed > 0:
        rate = done / elapsed
        line += f", {rate:.1f} runs/s"
        if max(2, ETA_AFTER * to_run) <= done < to_run:
            line += f", ETA {clock((to_run - done) / rate)}"
    return (
        f"{line}; good {state.good}, collided {state.collided}, stalled {state.stalled}, "
        f"failed {state.failed}"
    )
