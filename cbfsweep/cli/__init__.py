"""The ``cbfsweep`` command line: the only place that prints, draws progress and maps errors.

Each command module has its own ``typer.Typer()`` (``app``); :data:`app` merges them with
``add_typer`` and no group name, so every command keeps its own name (``cbfsweep run``).
"""

from __future__ import annotations

import sys

import typer

from ..exceptions import CbfsweepError
from .common import EXIT_BAD_INPUT

app = typer.Typer(
    name="cbfsweep",
    help="Sweep, score and learn ECBF safety-filter gains for a UR10 arm.",
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback(invoke_without_command=True)
def _root(ctx: typer.Context) -> None:
    """Sweep, score and learn ECBF safety-filter gains for a UR10 arm."""
    if ctx.invoked_subcommand is None:  # `cbfsweep` alone: the help, and exit code 2
        text = ctx.get_help()  # typer's rich help prints itself and returns ""
        if text:
            typer.echo(text)
        raise typer.Exit(EXIT_BAD_INPUT)


from . import (  # noqa: E402
    model_cmd,
    report_cmd,
    scenarios_cmd,
    search_cmd,
    simulate_cmd,
    sweep_cmd,
)

for _module in (simulate_cmd, sweep_cmd, model_cmd, scenarios_cmd, search_cmd, report_cmd):
    app.add_typer(_module.app)


def main() -> None:
    """Console-script entry point: one line on stderr and exit code 2 for bad input."""
    try:
        code = app(standalone_mode=False)
    except typer.Abort:
        sys.stderr.write("cbfsweep: interrupted\n")
        sys.exit(130)
    except typer.TyperException as exc:
        sys.stderr.write(f"cbfsweep: error: {exc.format_message()}\n")
        sys.exit(EXIT_BAD_INPUT if exc.exit_code == 2 else exc.exit_code)
    except CbfsweepError as exc:
        sys.stderr.write(f"cbfsweep: error: {exc}\n")
        sys.exit(EXIT_BAD_INPUT)
    sys.exit(code if isinstance(code, int) else 0)
