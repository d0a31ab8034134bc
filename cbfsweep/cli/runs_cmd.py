"""``cbfsweep runs | export``: list the runs of a results database, export them or a trajectory."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import pandas as pd
import typer
from rich.markup import escape
from rich.table import Table

from ..exceptions import ConfigError
from ..results.store import EXPORT_FORMATS, RUN_COLUMNS, STATUSES, Store
from .common import (
    MAX_ROW_ID,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    print_json,
    protects_arm,
    strict_float,
)
from .options import DEFAULT_DB, SweepDbOption, VerboseOption

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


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


__all__ = ["export_command", "runs_command"]
