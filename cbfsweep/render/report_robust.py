"""The report's robustness section: the nominal-best gains against the robust-best gains.

A database with a sampled sweep (``cbfsweep run --samples``) scored with ``score --robust``
gets, per radius, the pair the paper's score ranks first (on the controller's own model) and
the pair the robust score ranks first (docs/scoring.md), each with its fraction of safe
samples, worst and CVaR clearance and mean effort over the same sampled plants, and a figure
of both pairs' clearance over the samples. Without robust scores the section says how to get
them, and a database without samples has no section.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..results.robust import best_pairs, stored_robust_scores
from ..results.score import ranked_runs
from ..results.store import Store
from .figures import save
from .report_writer import Figure, Report


def robustness_table(best: pd.DataFrame) -> pd.DataFrame:
    """The report's table of :func:`~cbfsweep.results.robust.best_pairs`."""
    rows = []
    for row in best.to_dict(orient="records"):
        robust = not math.isnan(row["robust_k1"])
        nominal = not math.isnan(row["nominal_k1"])
        rows.append(
            {
                "r_o [m]": row["r_o"],
                "nominal best (κ1, κ2)": (
                    f"({row['nominal_k1']:g}, {row['nominal_k2']:g})" if nominal else "—"
                ),
                "nominal: safe samples": row["nominal_safe_fraction"],
                "nominal: worst clearance [m]": row["nominal_worst_clearance"],
                "nominal: mean effort [N·m·s]": row["nominal_mean_effort"],
                "robust best (κ1, κ2)": (
                    f"({row['robust_k1']:g}, {row['robust_k2']:g})" if robust else "none"
                ),
                "robust: safe samples": row["robust_safe_fraction"],
                "robust: worst clearance [m]": row["robust_worst_clearance"],
                "robust: CVaR clearance [m]": row["robust_cvar_clearance"],
                "robust: mean effort [N·m·s]": row["robust_mean_effort"],
            }
        )
    return pd.DataFrame(rows)


def _clearances(samples: pd.DataFrame, r_o: float, k1: float, k2: float) -> np.ndarray:
    if math.isnan(k1):
        return np.array([])
    part = samples[
        (np.abs(samples["r_o"] - r_o) <= 1e-9) & (samples["k1"] == k1) & (samples["k2"] == k2)
    ]
    values = pd.to_numeric(part["min_clearance"], errors="coerce").to_numpy(float)
    return values[np.isfinite(values)]


def draw_clearance_distributions(best: pd.DataFrame, samples: pd.DataFrame) -> plt.Figure:
    """Per radius, the minimum clearance of every sample of the nominal-best pair (left of
    each radius) and of the robust-best pair (right), with 0 (a collision) marked."""
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(best) + 2.0), 4.0))
    rng = np.random.default_rng(0)  # the horizontal jitter of the dots only
    for i, row in enumerate(best.to_dict(orient="records")):
        for offset, which, colour in ((-0.18, "nominal", "tab:red"), (0.18, "robust", "tab:blue")):
            values = _clearances(samples, row["r_o"], row[f"{which}_k1"], row[f"{which}_k2"])
            if values.size == 0:
                continue
            x = i + offset + rng.uniform(-0.06, 0.06, values.size)
            ax.scatter(x, values, s=10, color=colour, alpha=0.7, label=which if i == 0 else None)
            ax.hlines(values.min(), i + offset - 0.12, i + offset + 0.12, color=colour)
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xticks(range(len(best)), [f"{r:g}" for r in best["r_o"]])
    ax.set_xlabel("obstacle radius r_o [m]")
    ax.set_ylabel("minimum clearance of a sample [m]")
    ax.set_title("minimum clearance over the sampled plants")
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, [f"{label}-best pair" for label in labels], loc="best")
    fig.tight_layout()
    return fig


def add_robustness(report: Report, store: Store, scenario_hash: str) -> None:
    """Add the robustness table and figure for ``scenario_hash``, when it has samples."""
    samples = store.query("sample_runs", {"nominal_hash": scenario_hash})
    if samples.empty:
        return
    table = stored_robust_scores(store, scenario_hash)
    if table.empty:
        report.notes.append(
            "This scenario has sampled plants but no robust scores: `cbfsweep score --robust` "
            "adds the robustness section."
        )
        return
    settings = table.iloc[0]
    best = best_pairs(table, ranked_runs(store, rank_max=1, scenario_hash=scenario_hash))
    n = int(table["samples"].max())
    caption = (
        f"Per radius, the nominal-best pair (the paper's score, on the controller's own model) "
        f"and the robust-best pair (score --robust: alpha {settings['alpha']:g}, margin "
        f"{settings['margin']:g} m, safety {settings['safety']}) on the same {n} sampled "
        "plants: the fraction of samples that stay safe, the least and the CVaR (mean of the "
        "worst 10 %) of their minimum clearance, and the mean effort."
    )
    report.tables.append(
        ("Robustness: nominal-best against robust-best gains", caption, robustness_table(best))
    )
    save(draw_clearance_distributions(best, samples), report.out_dir / "robust_clearance.png")
    report.figures.append(
        Figure(
            "robust_clearance.png",
            "Clearance over the sampled plants",
            f"Minimum clearance of each of the {n} sampled plants, for the nominal-best pair "
            "(red) and the robust-best pair (blue) of each radius; a bar marks the worst "
            "sample, and a dot below 0 is a collision.",
        )
    )


__all__ = ["add_robustness", "draw_clearance_distributions", "robustness_table"]
