"""``cbfsweep predict`` and ``cbfsweep validate``: a gain model's κ1, κ2 used and judged.

predict → κ1, κ2 for one radius (and a run with them, or a local search from them); validate →
runs at held-out radii judged against a local grid (docs/scoring.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from ..core.cbf import AUTO
from ..core.config import RunSpec, load_scenario
from ..core.simulate import Simulator
from ..pipeline.grids import LOCAL_FACTOR
from ..search.refine import check_refine_budget
from .common import (
    MAX_COUNT,
    cli_errors,
    configure_logging,
    console,
    print_json,
    protects_arm,
    strict_float,
)
from .options import (
    REFINE_DB,
    DbOption,
    DbScenarioFileOption,
    DbScenarioHashOption,
    JsonOption,
    RefineDbOption,
    RefineOption,
    VerboseOption,
)
from .refinement import print_refinement, refine_prediction
from .run_summary import print_summary, result_payload
from .tables import compact_table

if TYPE_CHECKING:  # scikit-learn and skops take seconds to import
    from ..pipeline.surrogate import GainPrediction
    from ..pipeline.validate import Validation

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


def _prediction_lines(prediction: GainPrediction, kind: str) -> list[str]:
    p = prediction
    at = "".join(f", {name} = {value:g}" for name, value in p.features.items())
    lines = [f"r_o = {p.r_o:g} m{at} ({kind}): κ1 = {p.k1:.3f}, κ2 = {p.k2:.3f}"]
    if p.k1_interval is not None and p.k2_interval is not None:
        lines.append(
            f"95 % interval: κ1 ∈ [{p.k1_interval[0]:.2f}, {p.k1_interval[1]:.2f}], "
            f"κ2 ∈ [{p.k2_interval[0]:.2f}, {p.k2_interval[1]:.2f}]"
        )
    if p.clipped:
        lines.append(
            f"[yellow]clipped {', '.join(p.clipped)} to the grid's gain range "
            f"(raw κ1 = {p.raw_k1:g}, κ2 = {p.raw_k2:g})[/]"
        )
    if p.extrapolated:
        outside = ", ".join(p.out_of_range) or "r_o"
        lines.append(f"[yellow]{outside} outside the trained range: extrapolation[/]")
    return lines


@app.command()
def predict(
    model_path: Annotated[Path, typer.Option("--model", help="Model file (cbfsweep train).")],
    r_o: Annotated[
        float, typer.Option("--r-o", parser=strict_float, help="Obstacle radius [m], > 0.")
    ],
    simulate: Annotated[
        bool, typer.Option("--simulate", help="Run the scenario with the predicted gains.")
    ] = False,
    scenario: Annotated[
        Path | None,
        typer.Option(
            "--scenario",
            help="TOML file whose [scenario] overrides defaults; must be the model's own, "
            "except in the features a family model learned, which it gives.",
        ),
    ] = None,
    solver: Annotated[str, typer.Option("--solver", help="QP path of --simulate.")] = AUTO,
    refine: RefineOption = None,
    refine_db: RefineDbOption = REFINE_DB,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Predict κ1, κ2 for one radius; with --simulate, run them and report the metrics.

    With --refine N, a local search starts at the prediction (simulation 1) and spends at most
    N simulations, stored in --db; the best gains found are reported (docs/search.md).
    """
    configure_logging(verbose)
    with cli_errors():
        from ..pipeline.surrogate import GainModel

        if refine is not None:
            check_refine_budget(refine)
        gain_model = GainModel.load(model_path)
        given = load_scenario(scenario) if scenario is not None else None
        features = gain_model.features_of(given)  # a family model's, before anything runs
        if given is not None or simulate or refine is not None:
            scenario_obj = gain_model.scenario_for(given, f"--scenario {scenario}")
        prediction = gain_model.predict(r_o, features)
        result = None
        if simulate and refine is None:  # refine's simulation 1 is the prediction's run
            spec = RunSpec(prediction.r_o, prediction.k1, prediction.k2)
            result = Simulator(scenario_obj, solver).run(spec)
        refined = None
        if refine is not None:
            refined = refine_prediction(
                refine_db,
                scenario_obj,
                solver,
                prediction.r_o,
                prediction.k1,
                prediction.k2,
                refine,
                gain_model.metadata.gain_range,
                quiet=json_out,
            )
    if json_out:
        payload: dict[str, Any] = {
            "model": gain_model.kind,
            "scenario_hash": gain_model.metadata.scenario_hash or None,
            "model_score": gain_model.metadata.score,
            **prediction.as_dict(),
        }
        if result is not None:
            payload.update(result_payload(result))
        if refined is not None:
            payload.update(refined.as_dict())
        print_json(payload)
        return
    for line in _prediction_lines(prediction, gain_model.kind):
        console.print(line)
    if result is not None:
        print_summary(result, protects_arm(scenario_obj))
        verdict = (
            "a good run"
            if result.metrics.good_run
            else f"NOT a good run ({result.metrics.outcome})"
        )
        console.print(f"good_run = {result.metrics.good_run}: the predicted gains give {verdict}")
    if refined is not None:
        print_refinement(refined)


@app.command()
def validate(
    model_path: Annotated[Path, typer.Option("--model", help="Model file (cbfsweep train).")],
    db: DbOption,
    radii: Annotated[
        str, typer.Option("--radii", help="Held-out radii [m], comma-separated.")
    ] = "0.12,0.35,0.45,0.55",
    jobs: Annotated[
        int, typer.Option("--jobs", min=1, max=MAX_COUNT, help="Parallel simulations.")
    ] = 2,
    factor: Annotated[
        float,
        typer.Option(
            "--factor", parser=strict_float, help="Ratio between neighbours of the 3×3 local grid."
        ),
    ] = LOCAL_FACTOR,
    solver: Annotated[str, typer.Option("--solver", help="QP path of the simulations.")] = AUTO,
    scenario_hash: DbScenarioHashOption = None,
    scenario_file: DbScenarioFileOption = None,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Simulate the model's gains at held-out radii; good run or not, and score vs a local grid.

    Exit code 0 when every radius is a good run, 1 when one is not, 2 for bad input.
    """
    configure_logging(verbose)
    with cli_errors():
        from ..pipeline.surrogate import GainModel, parse_radii
        from ..pipeline.validate import validate_in_database

        values = parse_radii(radii)
        gain_model = GainModel.load(model_path)
        validation = validate_in_database(
            db,
            gain_model,
            values,
            scenario_hash_option=scenario_hash,
            scenario_file=scenario_file,
            solver=solver,
            jobs=jobs,
            factor=factor,
        )
    _print_validation(validation, json_out)
    if validation.failures:
        raise typer.Exit(1)


def _print_validation(validation: Validation, json_out: bool) -> None:
    """The JSON object or the table of ``validate``."""
    results, failures = validation.radii, validation.failures
    key, effort, factor = validation.scenario_hash, validation.effort, validation.factor
    if json_out:
        print_json(validation.as_dict())
    else:
        view = compact_table(
            "r_o [m]", "κ1", "κ2", "outcome", "clearance", "rel. score", "good nbrs", "best nbr"
        )
        for r in results:
            p = r.prediction
            marks = "".join(
                [
                    "*" if not r.held_out else "",
                    "†" if p.extrapolated else "",
                    "‡" if p.clipped else "",
                ]
            )
            colour = "green" if r.good_run else "red"
            view.add_row(
                f"{p.r_o:g}{marks}",
                f"{p.k1:.2f}",
                f"{p.k2:.2f}",
                f"[{colour}]{r.metrics.outcome}[/]",
                f"{r.metrics.min_clearance:.4f}",
                f"{r.relative_score:.3f}",
                f"{sum(r.local_good)}/{len(r.local_gains)}",
                f"({r.best_k1:.3g}, {r.best_k2:.3g})" if r.best_k1 == r.best_k1 else "—",
            )
        view.caption = (
            "clearance: min distance to the obstacle \\[m]; rel. score: the prediction's score "
            "within its 3×3 neighbourhood / the best there"
            + ("; * a training radius" if any(not r.held_out for r in results) else "")
            + (
                "; † outside the trained range"
                if any(r.prediction.extrapolated for r in results)
                else ""
            )
            + ("; ‡ gains clipped" if any(r.prediction.clipped for r in results) else "")
        )
        console.print(
            f"{validation.model_kind} model, scenario {key}, local grid ×{factor:g}, "
            f"score on {effort}"
        )
        console.print(view)
        if failures:
            bad = ", ".join(f"{r.prediction.r_o:g} m ({r.metrics.outcome})" for r in failures)
            console.print(f"[bold red]NOT every radius is a good run: {bad}[/]")
        else:
            every = (
                "the one radius is"
                if len(results) == 1
                else f"every one of the {len(results)} radii is"
            )
            console.print(f"[bold green]{every} a good run[/]")
