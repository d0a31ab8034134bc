"""make check's subset: conftest.py marks slow every test that sweeps, simulates whole runs,
starts a cluster or a subprocess, directly, through a fixture (the smoke database) or through a
helper of the tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import _is_slow_source

ROOT = Path(__file__).resolve().parent.parent


def _spawns() -> None:
    subprocess.run([sys.executable, "-c", "pass"], check=True)


def _calls_a_helper_that_spawns() -> None:
    _spawns()


def _pure() -> int:
    return sum(range(3))


def _calls_only_pure() -> int:
    return _pure() + len(str(Path(".")))


def test_a_helper_that_spawns_makes_its_callers_slow_and_a_pure_one_does_not() -> None:
    seen: dict[object, bool] = {}
    assert _is_slow_source(_spawns, seen)
    assert _is_slow_source(_calls_a_helper_that_spawns, seen)
    assert not _is_slow_source(_pure, seen)
    assert not _is_slow_source(_calls_only_pure, seen)
    # a function of a library is not read (Path's source names no sweep, but it is not ours)
    assert not _is_slow_source(subprocess.run, seen)


def collected_fast(*paths: str) -> set[str]:
    """The test names ``pytest -m "not slow"`` collects from ``paths``."""
    listing = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "--collect-only", "-m", "not slow", *paths],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert listing.returncode == 0, listing.stdout + listing.stderr
    return {line.split("::", 1)[1] for line in listing.stdout.splitlines() if "::" in line}


def test_make_check_leaves_out_the_smoke_database_and_subprocesses_only() -> None:
    fast = collected_fast("tests/test_report_split.py", "tests/test_cli_simulate.py")
    # uses the smoke database (a sweep) / runs the console script in a subprocess
    assert "test_best_table_picks_the_first_of_the_one_ranking" not in fast
    assert "test_the_report_draws_only_the_grid_runs" not in fast
    assert "test_console_script_turns_usage_errors_into_one_line" not in fast
    # simulates a whole run (the simulate command)
    assert "test_json_reports_a_good_run_for_moderate_gains" not in fast
    # a table of five made-up runs; the size of the render modules
    assert "test_best_table_breaks_ties_by_k1_then_k2_then_run_id" in fast
    assert any(name.startswith("test_a_render_module_is_under_400_lines") for name in fast)
