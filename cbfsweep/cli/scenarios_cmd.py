"""``cbfsweep scenarios``: the scenarios of a database, to match a TOML file to its hash."""

from __future__ import annotations

import json
from typing import Any

import typer
from rich import box
from rich.markup import escape
from rich.table import Table

from ..core.config import Scenario
from ..pipeline.dataset import scenario_differences, stored_scenarios
from ..results.store import Store
from .common import (
    cli_errors,
    configure_logging,
    console,
    print_json,
)
from .options import DbOption, JsonOption, VerboseOption

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


def _value(value: Any) -> str:
    return json.dumps(value) if not isinstance(value, str) else repr(value)


@app.command()
def scenarios(db: DbOption, json_out: JsonOption = False, verbose: VerboseOption = False) -> None:
    """List the scenarios of a database: hash, the fields that differ from the default, runs.

    The hash is what --scenario-hash takes; --scenario FILE is matched to it the same way.
    """
    configure_logging(verbose)
    with cli_errors(), Store.open(db, read_only=True) as store:
        found = stored_scenarios(store)
    default = Scenario()
    rows: list[dict[str, Any]] = [
        {
            "scenario_hash": key,
            "runs": runs,
            "differs_from_default": {
                name: mine for name, (mine, _) in scenario_differences(scenario, default).items()
            },
            "scenario": scenario.as_dict(),
        }
        for key, scenario, runs in found
    ]
    if json_out:
        print_json({"db": str(db), "scenarios": rows})
        return
    if not rows:
        console.print(f"{db}: no runs, so no scenario")
        return
    table = Table(box=box.SIMPLE_HEAD, pad_edge=False, header_style="bold")
    table.add_column("scenario hash", no_wrap=True)
    table.add_column("runs", justify="right")
    table.add_column("differs from the default scenario")
    for row in rows:
        changes = row["differs_from_default"]
        text = ", ".join(f"{name} = {_value(v)}" for name, v in changes.items())
        table.add_row(row["scenario_hash"], str(row["runs"]), escape(text or "(the default)"))
    console.print(table)
