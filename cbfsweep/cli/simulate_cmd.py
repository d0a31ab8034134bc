"""``cbfsweep simulate``: one run, its metrics, and optionally its plot."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from ..core.cbf import AUTO
from ..core.config import RunSpec, load_scenario
from ..core.metrics import Metrics
from ..core.simulate import RunResult, Simulator
from .common import (
    JsonOption,
    VerboseOption,
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    print_json,
    protects_arm,
    strict_float,
    write_atomically,
)

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()

#: What ``--plot`` writes: matplotlib picks the format by the suffix.
PLOT_SUFFIXES = (".png", ".svg", ".pdf")


def result_payload(result: RunResult) -> dict[str, object]:
    """The JSON object of a run: r_o, k1, k2, run_id, solver, outcome and every metric."""
    spec = result.spec
    return {
        "r_o": spec.r_o,
        "k1": spec.k1,
        "k2": spec.k2,
        "run_id": result.run_id,
        "solver": result.solver,
        "outcome": result.metrics.outcome,
        **result.metrics.as_dict(),
    }


def clearance_rows(m: Metrics, whole_arm: bool) -> list[tuple[str, str, str]]:
    """The (metric, value, unit) rows of the arm's and the meshes' clearance of a run.

    The body spheres' clearance when the run protects the arm (``whole_arm``: its closest body
    and obstacle too); the collision meshes' clearance when it was computed (not NaN).
    """
    rows = []
    if whole_arm and math.isfinite(m.min_clearance_arm):
        rows.append(("min_clearance_arm (body spheres)", f"{m.min_clearance_arm:.4f}", "m"))
        rows.append(("closest body / obstacle", f"{m.closest_body} / {m.closest_obstacle}", ""))
    if math.isfinite(m.min_clearance_mesh):
        rows.append(("min_clearance_mesh (URDF meshes)", f"{m.min_clearance_mesh:.4f}", "m"))
    return rows


def print_summary(result: RunResult, whole_arm: bool = False) -> None:
    """A readable table of one run's metrics (``whole_arm``: its scenario protects the arm,
    :func:`protects_arm`, so its body spheres' clearance is shown too)."""
    m = result.metrics
    spec = result.spec
    colour = {"good": "green", "collided": "red", "stalled": "yellow"}.get(m.outcome, "magenta")
    console.print(
        f"r_o = {spec.r_o:g} m, κ1 = {spec.k1:g}, κ2 = {spec.k2:g} "
        f"({'real' if spec.real_poles else 'complex'} ECBF poles), solver {result.solver}: "
        f"[bold {colour}]{m.outcome}[/]"
    )
    table = Table(show_header=True, header_style="bold")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("unit")
    rows = [
        ("min_clearance", f"{m.min_clearance:.4f}", "m"),
        *clearance_rows(m, whole_arm),
        ("min_h", f"{m.min_h:.5f}", "m²"),
        ("end_error", f"{m.end_error:.4f}", "m"),
        ("collided / reached / good_run", f"{m.collided} / {m.reached} / {m.good_run}", ""),
        ("ctrl_effort", f"{m.ctrl_effort:.2f}", "N·m·s"),
        ("ctrl_effort_dyn (without gravity)", f"{m.ctrl_effort_dyn:.2f}", "N·m·s"),
        ("track_sep", f"{m.track_sep:.4f}", "m·s"),
        ("qp_active_fraction", f"{m.qp_active_fraction:.3f}", ""),
        ("qp_failures", f"{m.qp_failures}", "steps"),
        ("max_velocity_ratio", f"{m.max_velocity_ratio:.2f}", "× URDF limit"),
        ("max_effort_ratio", f"{m.max_effort_ratio:.2f}", "× URDF limit"),
        ("steps / wall_time_s", f"{m.steps} / {m.wall_time_s:.3f}", "s"),
    ]
    for row in rows:
        table.add_row(*row)
    console.print(table)
    if whole_arm and m.collided_arm:
        console.print(
            f"[red]a body sphere entered obstacle {m.closest_obstacle}: {m.closest_body}, "
            f"min_clearance_arm = {m.min_clearance_arm:.4f} m[/]"
        )
    if m.min_clearance_mesh < 0:
        console.print(
            f"[red]the protected links' collision meshes entered an obstacle: "
            f"min_clearance_mesh = {m.min_clearance_mesh:.4f} m[/]"
        )
    if m.qp_failures:
        console.print(
            f"[yellow]the QP had no solution at {m.qp_failures} steps (first at "
            f"t = {m.qp_first_failure_t:.3f} s); the nominal torque was applied there[/]"
        )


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
        simulator = Simulator(load_scenario(scenario), solver)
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
