"""The scenario family's figure: the model's κ1, κ2 over the family's features (the report's
family section, :mod:`cbfsweep.render.report_family`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..pipeline.surrogate import GainModel
from .figures import save


def _grid_axes(
    model: GainModel, table: pd.DataFrame
) -> tuple[list[str], dict[str, np.ndarray], float]:
    """The two features drawn, a 40-point range of each and the radius (the table's median)."""
    names = list(model.metadata.scenario_features)
    ranges = model.metadata.ranges
    drawn = names[:2]
    axes = {n: np.linspace(*ranges[n], 40) for n in drawn}
    radii = np.sort(table["r_o [m]"].unique())
    return drawn, axes, float(radii[len(radii) // 2])


def _other_features(
    names: Sequence[str], drawn: Sequence[str], table: pd.DataFrame, at: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """Features not drawn: linear in the last drawn one when the table makes them a function
    of it (a zipped axis, e.g. t_end with t_move), else their median."""
    out = {}
    last = drawn[-1]
    for name in names:
        if name in drawn:
            continue
        pairs = table[[last, name]].drop_duplicates()
        if pairs[last].is_unique and len(pairs) > 1:
            pairs = pairs.sort_values(last)
            out[name] = np.interp(at[last], pairs[last], pairs[name])
        else:
            out[name] = np.full_like(at[last], float(table[name].median()))
    return out


def figure_family_gains(model: GainModel, searches: pd.DataFrame, path: Path) -> str:
    """κ1 and κ2 predicted over the first two scenario features (or one) at the median radius."""
    names = list(model.metadata.scenario_features)
    drawn, axes, r_o = _grid_axes(model, searches)
    fig, panels = plt.subplots(1, 2, figsize=(11, 4.2))
    at_radius = searches[np.isclose(searches["r_o [m]"], r_o)]
    if len(drawn) == 1:
        x = axes[drawn[0]]
        others = _other_features(names, drawn, searches, {drawn[0]: x})
        X = np.column_stack([np.full_like(x, r_o), *[others.get(n, x) for n in names]])
        gains = np.clip(model.predict_raw(X)[0], *model.metadata.gain_range)
        for j, ax in enumerate(panels):
            ax.plot(x, gains[:, j], color="tab:blue", label=f"{model.kind} prediction")
            ax.scatter(at_radius[drawn[0]], at_radius[("κ1", "κ2")[j]], color="k", label="search")
            ax.set_xlabel(drawn[0])
            ax.set_ylabel(("κ1 [1/s²]", "κ2 [1/s]")[j])
            ax.legend()
    else:
        gx, gy = np.meshgrid(axes[drawn[0]], axes[drawn[1]])
        flat = {drawn[0]: gx.ravel(), drawn[1]: gy.ravel()}
        others = _other_features(names, drawn, searches, flat)
        columns = [flat[n] if n in flat else others[n] for n in names]
        X = np.column_stack([np.full(gx.size, r_o), *columns])
        gains = np.clip(model.predict_raw(X)[0], *model.metadata.gain_range)
        for j, ax in enumerate(panels):
            mesh = ax.pcolormesh(gx, gy, gains[:, j].reshape(gx.shape), shading="auto")
            fig.colorbar(mesh, ax=ax, label=("κ1 [1/s²]", "κ2 [1/s]")[j])
            ax.scatter(at_radius[drawn[0]], at_radius[drawn[1]], c="w", edgecolors="k", s=30)
            for _, row in at_radius.iterrows():
                value = row[("κ1", "κ2")[j]]
                if not math.isnan(value):
                    ax.annotate(f"{value:g}", (row[drawn[0]], row[drawn[1]]), fontsize=7)
            ax.set_xlabel(drawn[0])
            ax.set_ylabel(drawn[1])
    for j, ax in enumerate(panels):
        ax.set_title(f"{('κ1', 'κ2')[j]} predicted at r_o = {r_o:g} m ({model.kind})")
    save(fig, path)
    return (
        f"κ1 and κ2 that the family's {model.kind} model predicts at r_o = {r_o:g} m (the "
        f"family's middle radius) over {' × '.join(drawn)}, clipped to the gain range; the "
        "dots are the family's points at that radius, labelled with the search's answer there."
        + (
            " Features not drawn follow the family's table ("
            + ", ".join(n for n in names if n not in drawn)
            + ")."
            if len(names) > len(drawn)
            else ""
        )
    )


__all__ = ["figure_family_gains"]
