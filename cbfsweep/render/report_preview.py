"""The report's first figure: the setup of the scenario drawn, as ``cbfsweep preview`` shows it.

The nominal tool path, the obstacles and the arm (:func:`cbfsweep.render.preview.draw_preview`)
at the stored radius nearest :data:`~cbfsweep.pipeline.preview.DEFAULT_R_O`, with each
obstacle's start clearance, closest approach and warnings in the caption.
"""

from __future__ import annotations

import pandas as pd

from ..core.simulate import Simulator
from ..pipeline.preview import Preview, nearest_radius, preview_scenario
from .figures import save
from .preview import draw_preview
from .report_writer import Figure, Report

#: The file name of the setup figure in the report folder.
SETUP_FIGURE = "setup.png"


def setup_radius(runs: pd.DataFrame) -> float:
    """Of the radii of ``runs`` [m], the one nearest
    :data:`~cbfsweep.pipeline.preview.DEFAULT_R_O`."""
    return nearest_radius(runs["r_o"].to_numpy(dtype=float).tolist())


def setup_caption(preview: Preview) -> str:
    """What the figure shows, and per obstacle its numbers and warnings."""
    parts = [
        f"The nominal tool path (forward kinematics of the reference motion, no filter) with "
        f"obstacle 0 at r_o = {preview.r_o:g} m, every obstacle at t = 0 (dashed: the track of a "
        "moving one) and the arm at the start, middle and end of the motion with its "
        + ("protected spheres." if preview.protects_arm else "tool sphere (r_ee).")
    ]
    for o in preview.obstacles:
        arm = (
            f", its closest body {o.start_clearance_arm:.3f} m ({o.start_closest_body})"
            if o.start_clearance_arm is not None
            else ""
        )
        parts.append(
            f"Obstacle {o.index} (r = {o.radius:g} m): the tool sphere clears it by "
            f"{o.start_clearance:.3f} m at the start{arm}; its centre comes within "
            f"{o.approach_distance:.3f} m of the path at t = {o.approach_time:.2f} s."
        )
    parts += [f"Warning: {w}." for w in preview.warnings]
    return " ".join(parts)


def add_setup(report: Report, sim: Simulator, runs: pd.DataFrame) -> None:
    """Draw the setup figure of ``sim``'s scenario into the report folder and add it."""
    preview = preview_scenario(sim.scenario, setup_radius(runs), sim)
    save(draw_preview(preview), report.out_dir / SETUP_FIGURE)
    title = "Setup — the nominal path, the obstacles and the arm"
    report.figures.append(Figure(SETUP_FIGURE, title, setup_caption(preview)))


__all__ = ["SETUP_FIGURE", "add_setup", "setup_caption", "setup_radius"]
