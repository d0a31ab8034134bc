"""What a command shows of one run: its JSON object and its table of metrics."""

from __future__ import annotations

import math

from rich.table import Table

from ..core.metrics import Metrics
from ..core.simulate import RunResult
from .common import console


def result_payload(result: RunResult) -> dict[str, object]:
    """The JSON object of a run: r_o, k1, k2, run_id, solver, engine, outcome and every
    metric."""
    spec = result.spec
    return {
        "r_o": spec.r_o,
        "k1": spec.k1,
        "k2": spec.k2,
        "run_id": result.run_id,
        "solver": result.solver,
        "engine": result.engine,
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
    :func:`~cbfsweep.cli.common.protects_arm`, so its body spheres' clearance is shown too)."""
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
