"""``cbfsweep falsify``: the plant in an uncertainty box that brings one gain pair closest to
collision (:mod:`cbfsweep.search.falsify`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from ..core.cbf import AUTO
from ..core.config import RunSpec, Scenario, load_scenario, read_toml
from ..core.scenario_file import scenario_toml
from ..core.uncertainty import uncertainty_from_table
from ..exceptions import ConfigError
from ..results.store import Store
from ..search.falsify import STRATEGIES, FalsifySettings, falsify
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


def _gains(
    r_o: float,
    k1: float | None,
    k2: float | None,
    model: Path | None,
    base: Scenario,
    scenario: Path | None,
) -> tuple[float, float, Scenario]:
    """(κ1, κ2) and the scenario: given, or what ``--model`` predicts at ``r_o`` (in the
    model's own scenario, or the family point ``--scenario`` gives)."""
    if model is None:
        if k1 is None or k2 is None:
            raise ConfigError("falsify needs --k1 and --k2, or --model")
        return k1, k2, base
    if k1 is not None or k2 is not None:
        raise ConfigError("--model predicts the gains: give it, or --k1 and --k2, not both")
    from ..pipeline.surrogate import GainModel  # scikit-learn: only with --model

    gain_model = GainModel.load(model)
    given = base if scenario is not None else None
    features = gain_model.features_of(given)
    the_scenario = gain_model.scenario_for(given, f"--scenario {scenario}")
    prediction = gain_model.predict(r_o, features)
    return prediction.k1, prediction.k2, the_scenario


@app.command("falsify")
def falsify_command(
    r_o: Annotated[float, typer.Option("--r-o", parser=strict_float, help="Obstacle radius [m].")],
    uncertainty: Annotated[
        Path, typer.Option("--uncertainty", help="TOML file with an [uncertainty] table.")
    ],
    db: DbOption,
    k1: Annotated[
        float | None,
        typer.Option("--k1", parser=strict_float, help="ECBF gain κ1 [1/s²] (or --model)."),
    ] = None,
    k2: Annotated[
        float | None,
        typer.Option("--k2", parser=strict_float, help="ECBF gain κ2 [1/s] (or --model)."),
    ] = None,
    model: Annotated[
        Path | None,
        typer.Option("--model", help="Falsify the gains this model (cbfsweep train) predicts."),
    ] = None,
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
    """Search an uncertainty box for the plant of least clearance for one gain pair (given,
    or predicted by --model at --r-o)."""
    configure_logging(verbose)
    with cli_errors():
        if out is not None:
            check_output_path(out, (".toml",), option="--out")
        settings = FalsifySettings(  # checked before the database is opened
            budget=budget, seed=seed, strategy=strategy, restarts=restarts
        )
        base = load_scenario(scenario)
        k1, k2, base = _gains(r_o, k1, k2, model, base, scenario)
        spec = RunSpec(r_o, k1, k2)
        box = uncertainty_from_table(
            read_toml(uncertainty).get("uncertainty"), source=str(uncertainty)
        )
        with Store.create_or_open(db) as store, status(f"falsify: {budget} simulations"):
            result = falsify(store, base, spec, box, settings, solver=solver)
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
        "r_o": r_o, "k1": k1, "k2": k2, "model": str(model) if model else None,
        "worst_min_clearance": worst.clearance,
        "collided": result.collided, "status": worst.status, "run_id": worst.run_id,
        "simulations": result.simulations, "new_runs": result.new_runs,
        "collisions": result.collisions, "first_collision": result.first_collision,
        "divergences": result.divergences,
        "least_clearance": result.least_clearance if math.isfinite(result.least_clearance)
        else None,
        "plant": result.scenario.plant.as_dict(), "uncertain": worst.values,
        "scenario_file": str(out) if out is not None else None, "sweep_id": result.sweep_id,
    }  # fmt: skip
    if json_out:
        print_json(payload)
        return
    verdict = (
        "collides"
        if result.collided
        else "no clearance: the run diverged"
        if worst.status == "diverged"
        else "stays clear"
    )
    clearance = f"clearance {worst.clearance:.4f} m" if math.isfinite(worst.clearance) else ""
    console.print(
        f"worst case: {worst.status} ({verdict}{', ' + clearance if clearance else ''}) after "
        f"{result.simulations} simulations ({result.new_runs} new); plant {worst.values}"
    )
    found = (
        f"{result.collisions} of them collided (the first after {result.first_collision} "
        "simulations)"
        if result.collisions
        else "none collided"
    )
    least = result.least_clearance
    console.print(
        f"{found}, {result.divergences} diverged"
        + (
            f"; least clearance of a run that did not diverge {least:.4f} m"
            if math.isfinite(least)
            else ""
        )
    )
    if out is not None:
        console.print(f"scenario written to {out} (cbfsweep simulate --scenario {out} replays it)")
