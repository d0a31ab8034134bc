"""The figure of ``cbfsweep compare-search``: best score found against simulations, per r_o."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..search import DEFAULT_BUDGET
from ..search.compare import DETERMINISTIC, Trial
from .figures import plt, save


def mean_curve(curves: Sequence[tuple[float, ...]], length: int) -> np.ndarray:
    """Mean over seeds; a search that stopped early keeps its last value."""
    padded = np.full((len(curves), length), np.nan)
    for row, curve in enumerate(curves):
        if curve:
            padded[row, : len(curve)] = curve
            padded[row, len(curve) :] = curve[-1]
    return np.asarray(np.nanmean(padded, axis=0), dtype=float)


def plot_curves(
    trials: Sequence[Trial], path: Path | str, *, quarter: int = DEFAULT_BUDGET
) -> Path:
    """Best-score-so-far (incumbent's grid score / grid best) against simulations, per r_o.

    One panel per radius; stochastic strategies show the mean over seeds (a seed that stopped
    early keeps its last value); greedy's curve ends with a dot where it stopped. Written as PNG.
    """
    radii = sorted({t.r_o for t in trials})
    strategies = list(dict.fromkeys(t.strategy for t in trials))
    columns = min(3, len(radii))
    rows = math.ceil(len(radii) / columns)
    fig, axes = plt.subplots(
        rows, columns, figsize=(4.2 * columns, 3.2 * rows), squeeze=False, sharey=True
    )
    colours = {"greedy": "tab:red", "random": "tab:gray", "tpe": "tab:blue", "cmaes": "tab:green"}
    for ax, r_o in zip(axes.flat, radii, strict=False):
        mine = [t for t in trials if t.r_o == r_o]
        for name in strategies:
            curves = [t.curve for t in mine if t.strategy == name]
            length = max((len(c) for c in curves), default=0)
            if length == 0:
                continue
            mean = mean_curve(curves, length)
            label = name if len(curves) == 1 else f"{name} (mean of {len(curves)})"
            x = np.arange(1, length + 1)
            ax.plot(x, mean, label=label, color=colours.get(name))
            if name in DETERMINISTIC:  # it stopped by itself here
                ax.plot(x[-1], mean[-1], marker="o", color=colours.get(name))
        ax.axhline(0.95, color="black", lw=0.6, ls=":")
        ax.axvline(quarter, color="black", lw=0.6, ls="--")
        ax.set_title(f"r_o = {r_o:g} m")
        ax.set_ylim(0.5, 1.02)  # below half the grid best is off the bottom
        ax.set_xlabel("simulations")
        ax.set_ylabel("best found / grid best")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(radii) :]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(
        "Grid score of the incumbent / grid best vs simulations (oracle mode; dotted: 95 %, "
        f"dashed: {quarter} simulations)"
    )
    fig.tight_layout()
    return save(fig, path)


__all__ = ["mean_curve", "plot_curves"]
