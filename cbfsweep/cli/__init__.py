"""The ``cbfsweep`` command line: the only place that prints, draws progress and maps errors.

Each command module has its own ``typer.Typer()`` (``app``); the root app merges them with
``add_typer`` and no group name, so every command keeps its own name (``cbfsweep run``).

``cbfsweep COMMAND`` imports only COMMAND's module (:data:`COMMAND_MODULES`): the model and
plot libraries (scikit-learn, skops, matplotlib) take seconds to import, and ``simulate`` or
``run`` need none of them. Help, and a name that is no command, load every module.

The help is click's plain text (``rich_markup_mode=None``, which the root passes to every
command): help strings are shown as written, so ``[m]`` and ``[scenario]`` are a unit and a
TOML table, not rich markup, and a flag is shown without a value.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from typing import Any

import typer

from ..exceptions import CbfsweepError
from .common import EXIT_BAD_INPUT, error_line, report_repeated_warnings

#: The command modules, in the order their commands are listed in the help.
MODULES = (
    "simulate_cmd",
    "preview_cmd",
    "sweep_cmd",
    "runs_cmd",
    "score_cmd",
    "dataset_cmd",
    "train_cmd",
    "predict_cmd",
    "export_cmd",
    "scenarios_cmd",
    "search_cmd",
    "compare_cmd",
    "build_dataset_cmd",
    "falsify_cmd",
    "family_cmd",
    "report_cmd",
)

#: Each command and the module that defines it (tests/test_cli_dispatch.py holds this equal to
#: what the modules register).
COMMAND_MODULES = {
    "simulate": "simulate_cmd",
    "preview": "preview_cmd",
    "run": "sweep_cmd",
    "runs": "runs_cmd",
    "export": "runs_cmd",
    "score": "score_cmd",
    "dataset": "dataset_cmd",
    "train": "train_cmd",
    "predict": "predict_cmd",
    "validate": "predict_cmd",
    "export-model": "export_cmd",
    "export-gains": "export_cmd",
    "scenarios": "scenarios_cmd",
    "search": "search_cmd",
    "compare-search": "compare_cmd",
    "build-dataset": "build_dataset_cmd",
    "falsify": "falsify_cmd",
    "offgrid": "family_cmd",
    "loso-regret": "family_cmd",
    "grid-partial": "family_cmd",
    "grid-subset": "family_cmd",
    "report": "report_cmd",
}


def _root(ctx: typer.Context) -> None:
    """Sweep, score and learn ECBF safety-filter gains for a UR10 arm."""
    if ctx.invoked_subcommand is None:  # `cbfsweep` alone: the help, and exit code 2
        typer.echo(ctx.get_help())
        raise typer.Exit(EXIT_BAD_INPUT)


def build_app(modules: Sequence[str] = MODULES) -> typer.Typer:
    """The root app with the commands of ``modules`` (names from :data:`MODULES`)."""
    root = typer.Typer(
        name="cbfsweep",
        help="Sweep, score and learn ECBF safety-filter gains for a UR10 arm.",
        add_completion=False,
        pretty_exceptions_enable=False,
        rich_markup_mode=None,
    )
    root.callback(invoke_without_command=True)(_root)
    for name in MODULES:
        if name in modules:
            root.add_typer(importlib.import_module(f"{__name__}.{name}").app)
    return root


def app_for(args: Sequence[str]) -> typer.Typer:
    """The root app that ``cbfsweep ARGS`` needs: the invoked command's module only."""
    command = next((a for a in args if not a.startswith("-")), None)
    module = COMMAND_MODULES.get(command) if command is not None else None
    return build_app((module,) if module is not None else MODULES)


_full_app: typer.Typer | None = None


def __getattr__(name: str) -> Any:
    """``cbfsweep.cli.app``: the root app with every command (built on first use)."""
    global _full_app
    if name == "app":
        if _full_app is None:
            _full_app = build_app()
        return _full_app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main() -> None:
    """Console-script entry point: one line on stderr and exit code 2 for bad input.

    At the end, the count of each warning that repeated (shown once while the command ran).
    """
    try:
        code = app_for(sys.argv[1:])(standalone_mode=False)
    except typer.Abort:
        report_repeated_warnings()
        sys.stderr.write("cbfsweep: interrupted\n")
        sys.exit(130)
    except typer.TyperException as exc:
        report_repeated_warnings()
        sys.stderr.write(f"cbfsweep: error: {exc.format_message()}\n")
        sys.exit(EXIT_BAD_INPUT if exc.exit_code == 2 else exc.exit_code)
    except CbfsweepError as exc:
        report_repeated_warnings()
        sys.stderr.write(f"cbfsweep: error: {error_line(exc)}\n")
        sys.exit(EXIT_BAD_INPUT)
    code = code if isinstance(code, int) else 0
    if code == 0:  # a refusal's one line, written by the command, stays the last line
        report_repeated_warnings()
    sys.exit(code)
