"""The setup figure: the nominal tool path, the obstacles and the arm, before any sweep.

Three orthogonal projections (top x-y, side x-z, front y-z), drawn to scale, and the tool
point's distance to each obstacle's surface over time. Circles are the spheres'
cross-sections through their centres. What is drawn comes from
:func:`cbfsweep.pipeline.preview.preview_scenario`.
"""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from ..pipeline.preview import FAR_MARGIN, Preview
from .figures import plt

#: The colours of the arm poses (start, middle, end).
POSE_COLOURS = ("tab:green", "tab:purple", "tab:red")
_VIEWS = (("top (x-y)", 0, 1), ("side (x-z)", 0, 2), ("front (y-z)", 1, 2))


def _draw_obstacles(ax: Axes, preview: Preview, i: int, j: int) -> None:
    """Each obstacle at t = 0 (filled), its track if it moves (dashed, with its sphere at the
    closest approach dotted and at the later arm poses dashed in their colours), and the tool
    point of its closest approach (×)."""
    for o in preview.obstacles:
        c = o.centre
        ax.add_patch(Circle((c[i], c[j]), o.radius, color="0.35", alpha=0.45, lw=0))
        ax.annotate(str(o.index), (c[i], c[j]), ha="center", va="center", fontsize=8)
        if o.moving:
            track = preview.centres[:, o.index]
            ax.plot(track[:, i], track[:, j], "--", color="0.35", lw=0.9)
            at = track[int(np.argmin(np.abs(preview.t - o.approach_time)))]
            ax.add_patch(Circle((at[i], at[j]), o.radius, fill=False, ls=":", color="0.35"))
            for pose, colour in zip(preview.poses[1:], POSE_COLOURS[1:], strict=False):
                at = track[int(np.argmin(np.abs(preview.t - pose.t)))]
                ax.add_patch(Circle((at[i], at[j]), o.radius, fill=False, ls="--", color=colour))
        p = o.approach_point
        ax.plot(p[i], p[j], "x", color="k", ms=7, mew=1.5)


def _draw_arm(ax: Axes, preview: Preview, i: int, j: int) -> None:
    """The arm's joint origins and protected spheres at each pose."""
    for pose, colour in zip(preview.poses, POSE_COLOURS, strict=False):
        ax.plot(pose.chain[:, i], pose.chain[:, j], "-o", color=colour, lw=1.4, ms=2.5)
        for centre, radius in zip(pose.spheres, preview.body_radii, strict=True):
            ax.add_patch(
                Circle((centre[i], centre[j]), radius, fill=False, color=colour, lw=0.6, alpha=0.8)
            )


def _legend(ax: Axes, preview: Preview) -> None:
    """What the lines and markers of the projections are."""
    handles = [
        Line2D([], [], color="k", lw=1.6, label="nominal tool path (dot: start)"),
        Line2D([], [], color="k", marker="x", ls="", mew=1.5, label="closest approach"),
        Patch(color="0.35", alpha=0.45, label="obstacle at t = 0"),
    ]
    if any(o.moving for o in preview.obstacles):
        handles.append(Line2D([], [], color="0.35", ls="--", label="moving obstacle's track"))
    for pose, colour in zip(preview.poses, POSE_COLOURS, strict=False):
        handles.append(
            Line2D([], [], color=colour, marker="o", ms=3, label=f"arm at t = {pose.t:g} s")
        )
    ax.legend(handles=handles, fontsize=7, loc="best")


def _projection(ax: Axes, preview: Preview, name: str, i: int, j: int) -> None:
    path = preview.path
    ax.plot(path[:, i], path[:, j], color="k", lw=1.6)
    ax.plot(path[0, i], path[0, j], "o", color=POSE_COLOURS[0], ms=6)
    _draw_obstacles(ax, preview, i, j)
    _draw_arm(ax, preview, i, j)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel(f"{'xyz'[i]} [m]")
    ax.set_ylabel(f"{'xyz'[j]} [m]")
    ax.set_title(name)
    ax.grid(alpha=0.3)


def _distance_panel(ax: Axes, preview: Preview) -> None:
    """|p_ee(t) − c_j(t)| − r_j against t, with the tool sphere, barrier and far lines."""
    sc = preview.scenario
    for o in preview.obstacles:
        gap = np.linalg.norm(preview.path - preview.centres[:, o.index], axis=1) - o.radius
        ax.plot(preview.t, gap, lw=1.3, label=f"obstacle {o.index} (r = {o.radius:g} m)")
        ax.plot(o.approach_time, o.approach_distance - o.radius, "x", color="k", ms=7, mew=1.5)
    ax.axhline(sc.r_ee, color="tab:red", lw=1, ls="--", label=f"r_ee = {sc.r_ee:g} m: collision")
    ax.axhline(sc.r_ee + sc.r_pad, color="0.35", lw=1, ls=":", label="r_ee + r_pad: barrier")
    ax.axhline(FAR_MARGIN, color="tab:orange", lw=1, ls="-.", label=f"{FAR_MARGIN:g} m: far")
    for pose, colour in zip(preview.poses, POSE_COLOURS, strict=False):
        ax.axvline(pose.t, color=colour, lw=0.8, alpha=0.7)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tool point to obstacle surface [m]")
    ax.set_title("nominal path: distance to each obstacle")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")


def draw_preview(preview: Preview, title: str = "") -> Figure:
    """The setup figure of ``preview``: three projections and the distance over time.

    Black: the nominal tool path (start: a dot); grey discs: the obstacles at t = 0 (dashed:
    the track of a moving one, dotted: it at its closest approach, dashed circles in the pose
    colours: it at the middle and end poses); ×: each obstacle's closest approach on the path;
    green, purple, red: the arm's joint origins and protected spheres at the start, middle and
    end of the motion.
    """
    fig, grid = plt.subplots(2, 2, figsize=(11.0, 9.6), constrained_layout=True)
    axes = list(grid.flat)
    for ax, (name, i, j) in zip(axes[:3], _VIEWS, strict=True):
        _projection(ax, preview, name, i, j)
    _legend(axes[0], preview)
    _distance_panel(axes[3], preview)
    times = ", ".join(f"{p.t:g}" for p in preview.poses)
    spheres = "protected spheres" if preview.protects_arm else "tool sphere r_ee"
    fig.suptitle(
        title or f"setup: r_o = {preview.r_o:g} m; arm at t = {times} s with its {spheres}"
    )
    return fig


__all__ = ["POSE_COLOURS", "draw_preview"]
