"""``cbfsweep simulate`` through typer's CliRunner and the real console script."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app

runner = CliRunner()


def test_json_reports_a_good_run_for_moderate_gains():
    result = runner.invoke(app, ["simulate", "--r-o", "0.2", "--k1", "10", "--k2", "10", "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["good_run"] is True and payload["collided"] is False
    assert payload["reached"] is True
    for key in (
        "r_o",
        "k1",
        "k2",
        "min_clearance",
        "min_h",
        "end_error",
        "ctrl_effort",
        "track_sep",
        "qp_active_fraction",
        "qp_failures",
        "max_velocity_ratio",
        "max_effort_ratio",
        "steps",
        "wall_time_s",
    ):
        assert key in payload


def test_the_engines_agree_and_json_says_which_ran():
    """The default run is the compiled kernel's; ``--engine reference`` runs the Pinocchio
    loop: the same outcome and run id, every metric within rounding."""
    runs = {}
    for engine in ("auto", "reference"):
        result = runner.invoke(
            app, ["simulate", "--k1", "20", "--k2", "15", "--engine", engine, "--json"]
        )
        assert result.exit_code == 0, result.output
        runs[engine] = json.loads(result.stdout)
    kernel, reference = runs["auto"], runs["reference"]
    assert kernel["engine"] == "kernel" and reference["engine"] == "reference"
    assert kernel["run_id"] == reference["run_id"] and kernel["outcome"] == reference["outcome"]
    assert kernel["qp_active_fraction"] > 0.05  # the filter acted
    for name in ("min_clearance", "min_h", "ctrl_effort", "ctrl_effort_dyn", "track_sep"):
        assert kernel[name] == pytest.approx(reference[name], rel=1e-9), name


def test_json_reports_a_collision_for_weak_gains():
    result = runner.invoke(app, ["simulate", "--k1", "1", "--k2", "1", "--json"])
    assert result.exit_code == 0
    payload = json.loads(result.stdout)
    assert payload["collided"] is True and payload["good_run"] is False


def test_plot_writes_a_png(tmp_path: Path):
    out = tmp_path / "run.png"
    result = runner.invoke(app, ["simulate", "--plot", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 20_000


def test_summary_names_the_outcome():
    result = runner.invoke(app, ["simulate", "--k1", "10", "--k2", "100"])
    assert result.exit_code == 0
    assert "stalled" in result.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--r-o", "0"], "r_o [m] must be positive"),
        (["--r-o", "-0.2"], "r_o [m] must be positive"),
        (["--k1", "0"], "k1 must be positive"),  # nan: refused by parsing, test_bad_input
        (["--k2", "-3"], "k2 must be positive"),
        (["--r-o", "2.5"], "contains the start pose"),
        (["--solver", "nope"], "unknown or uninstalled QP solver"),
        (["--engine", "fast"], "unknown engine 'fast' for --engine; use auto, kernel, reference"),
        (["--solver", "clarabel", "--engine", "kernel"], "does not cover this scenario: solver"),
    ],
)
def test_bad_input_gives_one_line_and_exit_code_2(args: list[str], message: str):
    result = runner.invoke(app, ["simulate", *args])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert "Traceback" not in result.output


def test_bad_scenario_files(tmp_path: Path):
    malformed = tmp_path / "malformed.toml"
    malformed.write_text("[scenario\n")
    frame = tmp_path / "frame.toml"
    frame.write_text('[scenario]\nframe = "gripper"\n')
    for path, message in ((malformed, "malformed TOML"), (frame, "frame 'gripper' is not in")):
        result = runner.invoke(app, ["simulate", "--scenario", str(path)])
        assert result.exit_code == 2
        assert message in result.stderr


def test_console_script_turns_usage_errors_into_one_line():
    proc = subprocess.run(
        [sys.executable, "-c", "from cbfsweep.cli import main; main()", "simulate", "--k1", "abc"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "--k1" in proc.stderr and "Traceback" not in proc.stderr
