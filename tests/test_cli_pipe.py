"""Output to a pipe or a log file: whole lines, tables at their natural width, plain progress.

CliRunner's streams are not terminals, like ``cbfsweep run ... | cat`` or ``make run > log``.
The interval between two progress lines is set per test (0: every line; huge: only the last),
so no test depends on how fast the machine is.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app, common

runner = CliRunner()

#: 2 radii × 2 × 2 gains of the default scenario cut to 2 s: 8 short runs.
GRID_TOML = """\
[grid]
name = "pipe"
r_o = [0.1, 0.3]
k1 = [1, 10]
k2 = [1, 10]

[scenario]
t_end = 2.0
t_move = 1.5
"""
N_RUNS = 8

#: A progress line of a sweep on a pipe (cli/sweep_progress.py, ``ProgressView``).
SWEEP_LINE = re.compile(
    r"sweep: (\d+)/(\d+) runs \(\d+\.\d %\) in \d+:\d\d:\d\d"
    r"(, \d+\.\d runs/s(, ETA \d+:\d\d:\d\d)?)?"
    r"; good \d+, collided \d+, stalled \d+, failed \d+"
)


def sweep(grid_file: Path, db: Path, interval: float) -> str:
    """``cbfsweep run`` of the grid into ``db``, progress lines ``interval`` seconds apart."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(common, "PROGRESS_LINE_INTERVAL", interval)
        args = ["run", "--grid", str(grid_file), "--db", str(db), "--jobs", "1"]
        result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def piped_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The grid swept once with every progress line printed: the database and the output."""
    folder = tmp_path_factory.mktemp("pipe")
    grid = folder / "pipe.toml"
    grid.write_text(GRID_TOML)
    db = folder / "s.sqlite"
    return db, sweep(grid, db, 0.0)


def assert_whole_lines(output: str) -> None:
    for line in output.splitlines():
        assert not line.rstrip().endswith("…"), line
        assert line == line.rstrip(), f"padded line: {line!r}"


def test_a_piped_sweep_prints_plain_whole_progress_lines(piped_sweep: tuple[Path, str]) -> None:
    db, output = piped_sweep
    assert_whole_lines(output)
    assert "\x1b" not in output and "━" not in output  # no bar, no escape codes
    progress = [line for line in output.splitlines() if line.startswith("sweep:")]
    assert len(progress) >= 2, output  # the start and the end at least: interval 0
    for line in progress:
        assert SWEEP_LINE.fullmatch(line), line
    done = [tuple(map(int, SWEEP_LINE.fullmatch(line).groups()[:2])) for line in progress]
    assert done[0] == (0, N_RUNS) and done[-1] == (N_RUNS, N_RUNS)
    assert [d for d, _ in done] == sorted(d for d, _ in done)
    assert progress[-1].startswith(f"sweep: {N_RUNS}/{N_RUNS} runs (100.0 %)")
    assert "ETA" not in progress[-1]
    first = output.splitlines()[0]
    assert first == (
        f"grid pipe: {N_RUNS} runs, 0 already in {db}, {N_RUNS} to simulate in this process"
    )


def test_progress_lines_are_throttled_but_the_last_is_printed(tmp_path: Path) -> None:
    grid = tmp_path / "pipe.toml"
    grid.write_text(GRID_TOML)
    output = sweep(grid, tmp_path / "s.sqlite", 1e9)  # no line is due before the last
    progress = [line for line in output.splitlines() if line.startswith("sweep:")]
    assert len(progress) == 1 and progress[0].startswith(f"sweep: {N_RUNS}/{N_RUNS} runs")


def test_the_runs_table_keeps_its_natural_width_on_a_pipe(
    piped_sweep: tuple[Path, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    db, _ = piped_sweep
    monkeypatch.delenv("COLUMNS", raising=False)
    result = runner.invoke(app, ["runs", "--db", str(db)])
    assert result.exit_code == 0, result.output
    assert_whole_lines(result.output)
    lines = result.output.splitlines()
    assert max(len(line) for line in lines) > 80  # wider than rich's default for a pipe
    header = next(line for line in lines if "run_id" in line)
    for name in ("run_id", "r_o", "status", "min_clearance", "end_error", "ctrl_effort"):
        assert re.search(rf"\b{name}\b", header), (name, header)
    rows = [line for line in lines if re.match(r"│ [0-9a-f]{24} │", line)]
    assert len(rows) == N_RUNS  # whole run ids, one line per run
    assert f"{N_RUNS} runs" in lines


def test_log_records_on_a_pipe_are_one_plain_line(capsys: pytest.CaptureFixture[str]) -> None:
    common.configure_logging(False)
    message = "a warning longer than eighty columns, " * 4
    logging.getLogger("cbfsweep.test_cli_output").warning(message)
    assert capsys.readouterr().err == f"WARNING  {message}\n"


def test_a_piped_search_status_is_plain_lines_on_stderr(tmp_path: Path) -> None:
    """``compare-search``'s spinner on a terminal; on a pipe each of its texts, whole."""
    from test_search_oracle import GAINS, RADII, write_sweep

    from cbfsweep.core.config import RunSpec, Scenario
    from cbfsweep.results.store import Store

    db = tmp_path / "grid.sqlite"
    with Store.create_or_open(db) as store:
        grid = [RunSpec(r, k1, k2) for r in RADII for k1 in GAINS for k2 in GAINS]
        write_sweep(store, "fixture", grid, Scenario())
    args = ["compare-search", "--db", str(db), "--strategies", "greedy,random", "--seeds", "1"]
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(common, "PROGRESS_LINE_INTERVAL", 0.0)
        result = runner.invoke(app, [*args, "--budget", "5", "--out-dir", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    expected = [f"r_o={r:g} {name} seed 0" for r in RADII for name in ("greedy", "random")]
    assert sorted(result.stderr.splitlines()) == sorted(expected)


def test_a_progress_line_gives_no_eta_before_one_percent_of_the_runs() -> None:
    """The first run of a paper sweep carries the kernel's loading: no ETA from it."""
    from cbfsweep.cli.sweep_progress import plain_line
    from cbfsweep.pipeline.outcomes import SweepProgress

    first = plain_line(SweepProgress(1764, 0, 1764, 1, {"good": 1}), 6.0)
    later = plain_line(SweepProgress(1764, 0, 1764, 193, {"good": 133}), 11.0)
    last = plain_line(SweepProgress(1764, 0, 1764, 1764, {"good": 1239}), 46.0)
    assert SWEEP_LINE.fullmatch(first) and SWEEP_LINE.fullmatch(later), (first, later)
    assert "ETA" not in first and "0.2 runs/s" in first
    assert "ETA 0:01:29" in later  # (1764 − 193) / (193 / 11 s) = 89.5 s
    assert "ETA" not in last
