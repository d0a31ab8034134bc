"""Whole-arm figures: the arm's spheres at their closest approach, and clearance per body.

Both are drawn from a run's logged joint trajectory with forward kinematics, so they work for
any stored run (the database keeps q, not the body positions): the spheres are those of the
run's scenario (:attr:`cbfsweep.core.simulate.Simulator.bodies`), the obstacles its obstacles, with
the path of each moving one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from ..core.simulate import Simulator
from .figures import plt

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class BodyClearance:
    """Each body sphere's clearance to the nearest obstacle at each logged sample.

    Attributes:
        t: Sample times [s], shape (n,).
        clearance: min over obstacles j of |p_i − c_j| − r_i − r_j [m], shape (n, bodies).
        positions: Body sphere centres [m], shape (n, bodies, 3).
        centres: Obstacle centres [m], shape (n, obstacles, 3).
        names: Body names. radii: Body radii [m]. obstacle_radii: [m].
        chain: The joint origins, base to tip [m], shape (n, joints, 3): the arm's skeleton.
    """

    t: Array
    clearance: Array
    positions: Array
    centres: Array
    names: list[str]
    radii: Array
    obstacle_radii: Array
    chain: Array

    @property
    def closest(self) -> int:
        """The sample of the smallest clearance of any body."""
        return int(np.nanargmin(np.nanmin(self.clearance, axis=1)))


def body_clearance(sim: Simulator, columns: Mapping[str, Array], r_o: float) -> BodyClearance:
    """:class:`BodyClearance` of a run of ``sim``'s scenario from its trajectory columns."""
    nv = sim.robot.nv
    qs = np.column_stack([columns[f"q_{i}"] for i in range(nv)])
    t = np.asarray(columns["t"], dtype=float)
    ids = [body.frame_id for body in sim.bodies]
    model, robot_data = sim.robot.model, sim.robot.data
    positions, chain = [], []
    for q in qs:
        positions.append(sim.robot.frame_positions(q, ids))  # also places the joints
        chain.append([robot_data.oMi[j].translation.copy() for j in range(1, model.njoints)])
    obstacles = sim.obstacles(r_o)
    centres = np.stack([o.centres(t) for o in obstacles], axis=1)
    radii = np.array([body.radius for body in sim.bodies])
    obstacle_radii = np.array([o.radius for o in obstacles])
    points = np.array(positions)
    gap = np.linalg.norm(points[:, :, None, :] - centres[:, None, :, :], axis=3)
    clearance = (gap - obstacle_radii[None, None, :] - radii[None, :, None]).min(axis=2)
    names = [body.name for body in sim.bodies]
    return BodyClearance(
        t, clearance, np.array(positions), centres, names, radii, obstacle_radii, np.array(chain)
    )


def draw_whole_arm(data: BodyClearance, title: str = "") -> Figure:
    """Top (x-y) and side (x-z) views of the arm's spheres at the closest approach, every
    obstacle there, and the path each moving obstacle takes over the run (dashed)."""
    k = data.closest
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2))
    worst = int(np.nanargmin(data.clearance[k]))
    for ax, (i, j), label in zip(axes, [(0, 1), (0, 2)], ["x-y (top)", "x-z (side)"], strict=True):
        for b, (p, r) in enumerate(zip(data.positions[k], data.radii, strict=True)):
            colour = "tab:red" if data.clearance[k, b] < 0 else "tab:blue"
            edge = 2.0 if b == worst else 0.8
            ax.add_patch(Circle((p[i], p[j]), r, fill=False, color=colour, lw=edge))
        skeleton = data.chain[k]
        ax.plot(skeleton[:, i], skeleton[:, j], "-o", color="0.2", lw=1.5, ms=3)
        for o, r in enumerate(data.obstacle_radii):
            c = data.centres[k, o]
            ax.add_patch(Circle((c[i], c[j]), r, color="0.35", alpha=0.5, lw=0))
            ax.annotate(str(o), (c[i], c[j]), ha="center", va="center", fontsize=8)
            track = data.centres[:, o]
            if np.ptp(track, axis=0).max() > 1e-9:
                ax.plot(track[:, i], track[:, j], "--", color="0.35", lw=0.8)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xlabel(f"{'xyz'[i]} [m]")
        ax.set_ylabel(f"{'xyz'[j]} [m]")
        ax.set_title(label)
    clearance = float(data.clearance[k, worst])
    fig.suptitle(
        title
        or f"closest approach at t = {data.t[k]:.2f} s: {data.names[worst]}, {clearance:+.3f} m"
    )
    fig.tight_layout()
    return fig


def draw_body_clearance(data: BodyClearance, title: str = "") -> Figure:
    """Clearance over time of each body sphere to the nearest obstacle (0 = touching)."""
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for b, name in enumerate(data.names):
        ax.plot(data.t, data.clearance[:, b], lw=1.2 if b == 0 else 0.8, label=name)
    ax.axhline(0.0, color="tab:red", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("clearance to the nearest obstacle [m]")
    ax.set_title(title or "clearance per body sphere")
    if len(data.names) <= 16:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


__all__ = ["BodyClearance", "body_clearance", "draw_body_clearance", "draw_whole_arm"]
