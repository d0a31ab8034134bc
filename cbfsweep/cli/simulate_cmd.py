"""``cbfsweep simulate``: one run, its metrics, and optionally its plot."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..core.cbf import AUTO
from ..core.config import RunSpec, load_scenario
from ..core.simulate import RunResult, Simulator
from .common import (
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    print_json,
    protects_arm,
    strict_float,
    write_atomically,
)
from .options import JsonOption, VerboseOption
from .run_summary import print_summary, result_payload

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()

#: What ``--plot`` writes: matplotlib picks the format by the suffix.
PLOT_SUFFIXES = (".png", ".svg", ".pdf")


@app.command()
def simulate(
    r_o: Annotated[
        float, typer.Option("--r-o", parser=strict_float, help="Obstacle radius [m], > 0.")
    ] = 0.2,
    k1: Annotated[
        float, typer.Option("--k1", parser=strict_float, help="ECBF gain κ1 on h [1/s²], > 0.")
    ] = 10.0,
    k2: Annotated[
        float, typer.Option("--k2", parser=strict_float, help="ECBF gain κ2 on ḣ [1/s], > 0.")
    ] = 10.0,
    scenario: Annotated[
        Path | None,
        typer.Option("--scenario", help="TOML file whose [scenario] overrides defaults."),
    ] = None,
    solver: Annotated[
        str,
        typer.Option("--solver", help="auto, closed-form, or a qpsolvers backend (clarabel, …)."),
    ] = AUTO,
    json_out: JsonOption = False,
    plot: Annotated[
        Path | None,
        typer.Option("--plot", help="Write the path and h(t) figure to this .png (.svg, .pdf)."),
    ] = None,
    arm_plot: Annotated[
        Path | None,
        typer.Option(
            "--arm-plot",
            help="Write the whole-arm view (spheres at the closest approach, every obstacle).",
        ),
    ] = None,
    clearance_plot: Annotated[
        Path | None,
        typer.Option("--clearance-plot", help="Write each body sphere's clearance over time."),
    ] = None,
    engine: Annotated[
        str,
        typer.Option(
            "--engine",
            help="auto (the compiled kernel wherever it covers the scenario), kernel or reference.",
        ),
    ] = "auto",
    verbose: VerboseOption = False,
) -> None:
    """Simulate one run of the default (or given) scenario and report its metrics."""
    configure_logging(verbose)
    with cli_errors():
        for path, option in ((plot, "--plot"), (arm_plot, "--arm-plot")):
            if path is not None:
                check_output_path(path, PLOT_SUFFIXES, option=option)
        if clearance_plot is not None:
            check_output_path(clearance_plot, PLOT_SUFFIXES, option="--clearance-plot")
        spec = RunSpec(r_o=r_o, k1=k1, k2=k2)
        simulator = Simulator(load_scenario(scenario), solver, engine=engine)
        result = simulator.run(spec)
        if arm_plot is not None or clearance_plot is not None:
            _arm_figures(simulator, result, r_o, arm_plot, clearance_plot)
        if plot is not None:
            from ..render.figures import PathCurve, draw_paths, save

            fig = draw_paths(
                [
                    PathCurve(
                        f"κ1={k1:g}, κ2={k2:g} ({result.metrics.outcome})",
                        result.trajectory_columns(),
                        "tab:blue",
                    )
                ],
                [simulator.obstacle(r_o)],
                title=f"r_o = {r_o:g} m",
            )
            write_atomically(plot, lambda path: save(fig, path), option="--plot")
    if json_out:
        print_json(result_payload(result))
    else:
        print_summary(result, protects_arm(simulator.scenario))
        for path in (plot, arm_plot, clearance_plot):
            if path is not None:
                console.print(f"plot written to {path}")


def _arm_figures(
    simulator: Simulator,
    result: RunResult,
    r_o: float,
    arm_plot: Path | None,
    clearance_plot: Path | None,
) -> None:
    """Write the whole-arm view and the clearance per body of a run."""
    from ..render.arm_figures import body_clearance, draw_body_clearance, draw_whole_arm
    from ..render.figures import save

    data = body_clearance(simulator, result.trajectory_columns(), r_o)
    if arm_plot is not None:
        view = draw_whole_arm(data)
        write_atomically(arm_plot, lambda path: save(view, path), option="--arm-plot")
    if clearance_plot is not None:
        lines = draw_body_clearance(data)
        write_atomically(clearance_plot, lambda path: save(lines, path), option="--clearance-plot")
