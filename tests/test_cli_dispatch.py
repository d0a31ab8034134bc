"""``cbfsweep COMMAND`` loads only COMMAND's module; the dispatch table matches the modules."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys

import pytest
import typer
from typer.testing import CliRunner

from cbfsweep import cli

#: Imported by the model and report commands only: seconds each (docs/performance.md).
HEAVY = ("sklearn", "skops", "matplotlib", "scipy.stats", "optuna")


def _registered(module: str) -> set[str]:
    app = importlib.import_module(f"cbfsweep.cli.{module}").app
    group = typer.main.get_group(app)
    return set(group.commands)


def test_dispatch_table_names_every_command_of_every_module():
    registered = {name: module for module in cli.MODULES for name in _registered(module)}
    assert registered == cli.COMMAND_MODULES


def test_the_full_app_lists_every_command_in_its_help():
    result = CliRunner().invoke(cli.app, ["--help"])
    assert result.exit_code == 0
    for name in cli.COMMAND_MODULES:
        assert name in result.output


def _modules_after(args: list[str]) -> tuple[int, list[str]]:
    """Run ``cbfsweep ARGS`` in a fresh interpreter; its exit code and the heavy modules loaded."""
    code = (
        "import json, sys\n"
        f"sys.argv = ['cbfsweep', *{args!r}]\n"
        "from cbfsweep.cli import main\n"
        "try:\n    main()\nexcept SystemExit as exc:\n    status = exc.code\n"
        f"print(json.dumps([status, [m for m in {HEAVY!r} if m in sys.modules]]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    status, loaded = json.loads(out.stdout.strip().splitlines()[-1])
    return int(status or 0), loaded


@pytest.mark.parametrize(
    "args",
    [
        ["simulate", "--help"],
        ["run", "--help"],
        ["score", "--help"],
        ["dataset", "--help"],
        ["train", "--help"],
        ["search", "--help"],
        ["scenarios", "--help"],
    ],
)
def test_commands_that_need_no_model_or_plot_library_do_not_import_one(args):
    status, loaded = _modules_after(args)
    assert status == 0
    assert loaded == []


def test_an_unknown_command_is_refused_with_the_full_list():
    out = subprocess.run(
        [sys.executable, "-c", "from cbfsweep.cli import main; main()", "simulat"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 2
    assert "simulat" in out.stderr and out.stderr.count("\n") == 1
