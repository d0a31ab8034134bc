"""``cbfsweep falsify``: the plant in an uncertainty box that brings one gain pair closest to
collision (:mod:`cbfsweep.search.falsify`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from ..core.cbf import AUTO
from ..core.config import RunSpec, load_scenario, read_toml
from ..core.scenario_file import scenario_toml
from ..core.uncertainty import uncertainty_from_table
from ..results.store import Store
from ..search.falsify import STRATEGIES, check_strategy, falsify
from .common import (
    MAX_COUNT,
    MAX_SEED,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    print_json,
    status,
    strict_float,
    write_atomically,
)
from .options import DbOption, JsonOption, VerboseOption

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


@app.command("falsify")
def falsify_command(
    r_o: Annotated[float, typer.Option("--r-o", parser=strict_float, help="Obstacle radius [m].")],
    k1: Annotated[float, typer.Option("--k1", parser=strict_float, help="ECBF gain κ1 [1/s²].")],
    k2: Annotated[float, typer.Option("--k2", parser=strict_float, help="ECBF gain κ2 [1/s].")],
    uncertainty: Annotated[
        Path, typer.Option("--uncertainty", help="TOML file with an [uncertainty] table.")
    ],
    db: DbOption,
    budget: Annotated[
        int, typer.Option("--budget", min=1, max=MAX_COUNT, help="Simulations, >= 1.")
    ] = 100,
    seed: Annotated[int, typer.Option("--seed", min=0, max=MAX_SEED, help="Seed.")] = 0,
    strategy: Annotated[
        str, typer.Option("--strategy", help=f"{', '.join(STRATEGIES)} (Optuna).")
    ] = "cmaes",
    restarts: Annotated[
        int, typer.Option("--restarts", min=1, max=MAX_COUNT, help="Rounds of the budget.")
    ] = 2,
    scenario: Annotated[
        Path | None,
        typer.Option("--scenario", help="TOML file whose [scenario] overrides the defaults."),
    ] = None,
    solver: Annotated[str, typer.Option("--solver", help="auto, closed-form or a backend.")] = AUTO,
    out: Annotated[
        Path | None, typer.Option("--out", help="Write the worst case as a scenario TOML here.")
    ] = None,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Search an uncertainty box for the plant of least clearance for one gain pair."""
    configure_logging(verbose)
    with cli_errors():
        if out is not None:
            check_output_path(out, (".toml",), option="--out")
        check_strategy(strategy)  # before the database is opened
        spec = RunSpec(r_o, k1, k2)
        base = load_scenario(scenario)
        box = uncertainty_from_table(
            read_toml(uncertainty).get("uncertainty"), source=str(uncertainty)
        )
        with Store.create_or_open(db) as store, status(f"falsify: {budget} simulations"):
            result = falsify(
                store, base, spec, box, budget=budget, seed=seed, strategy=strategy,
                restarts=restarts, solver=solver,
            )  # fmt: skip
        if out is not None:
            worst = result.worst
            comment = (
                f"cbfsweep falsify: the worst case found for r_o = {r_o!r}, k1 = {k1!r}, "
                f"k2 = {k2!r}: {worst.status}, clearance {worst.clearance:.6g} m (run "
                f"{worst.run_id})\nreplay: cbfsweep simulate --r-o {r_o!r} --k1 {k1!r} --k2 {k2!r} "
                f"--scenario {out}"
            )
            text = scenario_toml(result.scenario, comment)
            write_atomically(out, lambda path: path.write_text(text), option="--out")
    worst = result.worst
    payload = {
        "r_o": r_o, "k1": k1, "k2": k2, "worst_min_clearance": worst.clearance,
        "collided": result.collided, "status": worst.status, "run_id": worst.run_id,
        "simulations": result.simulations, "new_runs": result.new_runs,
        "plant": result.scenario.plant.as_dict(), "uncertain": worst.values,
        "scenario_file": str(out) if out is not None else None, "sweep_id": result.sweep_id,
    }  # fmt: skip
    if json_out:
        print_json(payload)
        return
    verdict = "collides" if result.collided else "stays clear"
    clearance = f"clearance {worst.clearance:.4f} m" if math.isfinite(worst.clearance) else ""
    console.print(
        f"worst case: {worst.status} ({verdict}{', ' + clearance if clearance else ''}) after "
        f"{result.simulations} simulations ({result.new_runs} new); plant {worst.values}"
    )
    if out is not None:
        console.print(f"scenario written to {out} (cbfsweep simulate --scenario {out} replays it)")
