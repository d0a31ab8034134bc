"""Figures of runs: end-effector paths against the desired path and the obstacle, and h(t).

Matplotlib with the Agg backend (no screen needed). Library code: returns or saves figures,
never shows them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from ..core.barriers import SphereObstacle

Array = npt.NDArray[np.float64]
Columns = Mapping[str, Array]

OUTCOME_COLOURS = {"good": "tab:green", "collided": "tab:red", "stalled": "tab:orange"}


@dataclass(frozen=True)
class PathCurve:
    """One run to draw: a label and its trajectory columns (see metrics.trajectory_columns)."""

    label: str
    columns: Columns
    colour: str | None = None
    obstacle: SphereObstacle | None = None  #: for the clearance panel; default: the only one


def _spheres(ax: Axes, obstacle: SphereObstacle, i: int, j: int) -> None:
    c = obstacle.centre
    ax.add_patch(Circle((c[i], c[j]), obstacle.r_o, color="0.35", alpha=0.55, lw=0))
    ax.add_patch(
        Circle((c[i], c[j]), obstacle.r_o + obstacle.r_ee, fill=False, ls="--", color="0.35", lw=1)
    )
    ax.add_patch(Circle((c[i], c[j]), obstacle.r_m, fill=False, ls=":", color="0.35", lw=1))


def draw_paths(
    curves: Sequence[PathCurve],
    obstacles: Sequence[SphereObstacle],
    title: str = "",
    with_barrier: bool = True,
) -> Figure:
    """Top view (x-y), side view (x-z) and, optionally, h(t) and clearance(t) of runs.

    The obstacle is the filled disc (radius r_o), the dashed circle is r_o + r_ee (touching
    it means a collision) and the dotted circle is the barrier radius r_m = r_o + r_ee + r_pad.
    Circles are the sphere's cross-section through its centre, drawn to scale.
    """
    if with_barrier:
        fig, grid = plt.subplots(2, 2, figsize=(11.0, 9.2), constrained_layout=True)
        axes = list(grid.flat)
    else:
        fig, row = plt.subplots(1, 2, figsize=(10.4, 4.6), constrained_layout=True)
        axes = list(row)
    ref = curves[0].columns
    views = (("top view", 0, 1, "x [m]", "y [m]"), ("side view", 0, 2, "x [m]", "z [m]"))
    axis_names = ("x", "y", "z")
    for ax, (name, i, j, xlabel, ylabel) in zip(axes[:2], views, strict=True):
        ax.plot(
            ref[f"p_d_{axis_names[i]}"],
            ref[f"p_d_{axis_names[j]}"],
            color="k",
            lw=1.2,
            ls="--",
            label="desired path",
        )
        for curve in curves:
            c = curve.columns
            ax.plot(
                c[f"p_ee_{axis_names[i]}"],
                c[f"p_ee_{axis_names[j]}"],
                lw=1.6,
                color=curve.colour,
                label=curve.label,
            )
        for obstacle in obstacles:
            _spheres(ax, obstacle, i, j)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    if with_barrier:
        ax = axes[2]
        for curve in curves:
            ax.plot(
                curve.columns["t"],
                curve.columns["h"],
                lw=1.4,
                color=curve.colour,
                label=curve.label,
            )
        ax.axhline(0.0, color="tab:red", lw=1, ls="--", label="h = 0 (barrier)")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("h = |p − p_o|² − r_m² [m²]")
        ax.set_title("barrier value")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        _clearance_panel(axes[3], curves, obstacles)
    if title:
        fig.suptitle(title)
    return fig


def _clearance_panel(
    ax: Axes, curves: Sequence[PathCurve], obstacles: Sequence[SphereObstacle]
) -> None:
    """Clearance |p − p_o| − r_o − r_ee [m] against time, zoomed on the approach."""
    lowest = 0.0
    for curve in curves:
        obstacle = curve.obstacle or (obstacles[0] if len(obstacles) == 1 else None)
        if obstacle is None:
            continue
        c = curve.columns
        p = np.column_stack([c["p_ee_x"], c["p_ee_y"], c["p_ee_z"]])
        clearance = np.linalg.norm(p - obstacle.centre, axis=1) - obstacle.r_o - obstacle.r_ee
        lowest = min(lowest, float(np.nanmin(clearance)))
        ax.plot(c["t"], clearance, lw=1.4, color=curve.colour, label=curve.label)
    pad = obstacles[0].r_pad if obstacles else 0.0
    ax.axhline(0.0, color="tab:red", lw=1, ls="--", label="0: collision (touches r_o + r_ee)")
    ax.axhline(pad, color="0.35", lw=1, ls=":", label=f"{pad:g} m: barrier (r_pad)")
    ax.set_ylim(min(lowest * 1.1, -0.05), max(0.3, 3 * pad))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("clearance |p − p_o| − r_o − r_ee [m]")
    ax.set_title("clearance (zoomed)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")


def save(fig: Figure, path: Path | str, dpi: int = 120) -> Path:
    """Write ``fig`` as PNG (creating parent folders) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


@dataclass(frozen=True)
class GainCurve:
    """The gains one model predicts over a range of radii, and some of them simulated.

    Attributes:
        label: Legend text.
        r_o: Radii [m], shape (n,).
        gains: κ1 [1/s²] and κ2 [1/s] at each radius, shape (n, 2).
        points: Simulated predictions (r_o [m], κ1, κ2, good_run).
        colour: Matplotlib colour, or None for the next in the cycle.
    """

    label: str
    r_o: Array
    gains: Array
    points: Sequence[tuple[float, float, float, bool]] = ()
    colour: str | None = None


def draw_gain_curves(curves: Sequence[GainCurve], reference: Array | None = None) -> Figure:
    """κ1(r_o) and κ2(r_o) of several models side by side.

    Simulated predictions are drawn filled when they gave a good run and as × when not;
    ``reference`` (shape (m, 3): r_o, κ1, κ2), e.g. the best swept gains, as black dots.
    """
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.4), constrained_layout=True)
    for j, (ax, name) in enumerate(zip(axes, ("κ1 [1/s²]", "κ2 [1/s]"), strict=True)):
        for i, curve in enumerate(curves):  # line styles and sizes tell coinciding models apart
            (line,) = ax.plot(
                curve.r_o,
                curve.gains[:, j],
                lw=2.4 - 0.5 * (i % 3),
                ls=("-", "--", ":", "-.")[i % 4],
                color=curve.colour,
            )
            line.set_label(curve.label)
            for r_o, k1, k2, good in curve.points:
                ax.plot(
                    r_o,
                    (k1, k2)[j],
                    "o" if good else "x",
                    ms=10 - 2 * (i % 3),
                    color=line.get_color(),
                    mfc=line.get_color() if good else "none",
                )
        if reference is not None and len(reference):
            ax.plot(reference[:, 0], reference[:, 1 + j], "ko", ms=4, label="best swept gains")
        ax.set_xlabel("r_o [m]")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle("Gains each model predicts (markers: simulated; filled = good run, × = not)")
    return fig
