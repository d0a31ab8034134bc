"""The report's section on whole-arm safety: what the filter's spheres left unprotected.

The paper's filter watches one sphere at the end effector. For each radius the section counts
the good runs whose protected links' URDF collision meshes still enter an obstacle
(``min_clearance_mesh`` < 0, measured on the meshes over every step) and whose body spheres
touch one (``collided_arm``), and draws the good run that comes closest: the arm's builtin
sphere model at its closest approach, and the clearance of each sphere over time.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..core.bodies import robot_name
from ..core.simulate import Simulator
from ..results.store import Store
from .arm_figures import body_clearance, draw_body_clearance, draw_whole_arm
from .figures import save
from .report_writer import Figure, Report


def arm_safety_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per r_o: good runs, those whose meshes or body spheres enter an obstacle, the worst."""
    good = runs[runs["status"] == "good"]
    rows = []
    for r_o in sorted(set(good["r_o"].to_numpy(dtype=float))):
        part = good[good["r_o"] == r_o]
        mesh = pd.to_numeric(part["min_clearance_mesh"], errors="coerce")
        arm = part["collided_arm"].astype("boolean")
        rows.append(
            {
                "r_o [m]": r_o,
                "good runs": len(part),
                "mesh enters an obstacle": int((mesh < 0).sum()) if mesh.notna().any() else None,
                "a body sphere collides": int(arm.fillna(False).sum()),
                "worst min_clearance_mesh [m]": float(mesh.min()) if mesh.notna().any() else None,
            }
        )
    return pd.DataFrame(rows)


def add_whole_arm(report: Report, store: Store, runs: pd.DataFrame, sim: Simulator) -> None:
    """Add the whole-arm table and, when the meshes were measured, its two figures."""
    table = arm_safety_table(runs)
    mesh = pd.to_numeric(runs["min_clearance_mesh"], errors="coerce")
    measured = bool(mesh.notna().any())
    caption = (
        "Good runs whose protected links' URDF collision meshes enter an obstacle "
        "(min_clearance_mesh < 0, over every step), and whose body spheres collide "
        f"(collided_arm; bodies = {sim.scenario.bodies!r})."
    )
    if not measured:
        caption += (
            " The meshes were not measured for these runs (stored by a version before the "
            "whole-arm metrics, or a robot without a builtin sphere model)."
        )
    report.tables.append(("Whole-arm safety per obstacle radius", caption, table))
    if not measured:
        return
    good = runs[(runs["status"] == "good") & mesh.notna()]
    if good.empty:
        return
    worst = good.iloc[int(np.nanargmin(good["min_clearance_mesh"].to_numpy(dtype=float)))]
    drawn = sim
    if sim.scenario.bodies == "ee" and (sim.scenario.robot or robot_name(sim.robot.urdf_path)):
        drawn = Simulator(sim.scenario.replace(bodies="arm"), sim.solver)
    trajectory = store.trajectory(str(worst["run_id"]))
    columns = {str(c): trajectory[c].to_numpy(dtype=float) for c in trajectory.columns}
    data = body_clearance(drawn, columns, float(worst["r_o"]))
    label = (
        f"r_o = {float(worst['r_o']):g} m, κ = ({float(worst['k1']):g}, {float(worst['k2']):g}): "
        f"min_clearance_mesh {float(worst['min_clearance_mesh']):+.3f} m"
    )
    out = report.out_dir
    save(draw_whole_arm(data, title=f"closest approach, {label}"), out / "arm_closest.png")
    clearance = draw_body_clearance(data, title=f"clearance per body sphere, {label}")
    save(clearance, out / "arm_clearance.png")
    spheres = "the builtin whole-arm spheres" if drawn is not sim else "the scenario's spheres"
    report.figures.append(
        Figure(
            "arm_closest.png",
            "Whole arm at its closest approach",
            f"The good run whose meshes come closest ({label}), drawn with {spheres} "
            "(red: a sphere inside an obstacle) and the arm's joint origins; dashed: the path "
            "of a moving obstacle.",
        )
    )
    report.figures.append(
        Figure(
            "arm_clearance.png",
            "Clearance of each body sphere over time",
            f"Same run; body 0 is the end-effector sphere the paper's filter protects. Below 0 a "
            f"sphere is inside an obstacle. Worst sphere clearance "
            f"{float(np.nanmin(data.clearance)):+.3f} m.",
        )
    )


__all__ = ["add_whole_arm", "arm_safety_table"]
