"""What ``cbfsweep score --robust`` prints: per radius, the robust-best gain pair against the
nominal-best one on the same sampled plants (docs/scoring.md, Robust score)."""

from __future__ import annotations

import math
from typing import Any

import pandas as pd
from rich import box
from rich.table import Table

from ..results.robust import RobustSummary
from .common import console, print_json


def _cell(value: Any, fmt: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return fmt.format(value)


def print_robust(summary: RobustSummary, best: pd.DataFrame, json_out: bool) -> None:
    """The JSON object, or a line and a table, of ``score --robust``."""
    s = summary.settings
    if json_out:
        print_json(
            {
                "score": "robust",
                "pairs": summary.pairs,
                "robust_safe": summary.robust_safe,
                "robust_good": summary.robust_good,
                "samples": summary.samples,
                "alpha": s.alpha,
                "margin": s.margin,
                "cvar_level": s.cvar_level,
                "effort": s.effort,
                "safety": s.safety,
                "scored_at": summary.scored_at,
                "radii": [
                    {k: (v.item() if hasattr(v, "item") else v) for k, v in row.items()}
                    for row in best.to_dict(orient="records")
                ],
            }
        )
        return
    console.print(
        f"robust score of {summary.pairs} gain pairs over {summary.samples} sampled plants: "
        f"{summary.robust_safe} robust-safe, {summary.robust_good} robust-good "
        f"(alpha {s.alpha:g}, margin {s.margin:g} m, safety {s.safety}, {s.effort})"
    )
    table = Table(box=box.SIMPLE_HEAD, pad_edge=False, padding=(0, 1, 0, 0), header_style="bold")
    for title in ("r_o [m]", "robust best", "score", "safe", "worst [m]", "CVaR [m]", "effort",
                  "nominal best", "safe", "worst [m]", "effort"):  # fmt: skip
        table.add_column(title, justify="right")
    several = best["scenario_hash"].nunique() > 1
    for row in best.to_dict(orient="records"):
        label = f"{row['r_o']:g}" + (f" ({row['scenario_hash']})" if several else "")
        robust = (
            f"({row['robust_k1']:g}, {row['robust_k2']:g})"
            if not math.isnan(row["robust_k1"])
            else "none robust-good"
        )
        nominal = (
            f"({row['nominal_k1']:g}, {row['nominal_k2']:g})"
            if not math.isnan(row["nominal_k1"])
            else "—"
        )
        table.add_row(
            label,
            robust,
            _cell(row["robust_score"], "{:.4f}"),
            _cell(row["robust_safe_fraction"], "{:.0%}"),
            _cell(row["robust_worst_clearance"], "{:.4f}"),
            _cell(row["robust_cvar_clearance"], "{:.4f}"),
            _cell(row["robust_mean_effort"], "{:.1f}"),
            nominal,
            _cell(row["nominal_safe_fraction"], "{:.0%}"),
            _cell(row["nominal_worst_clearance"], "{:.4f}"),
            _cell(row["nominal_mean_effort"], "{:.1f}"),
        )
    console.print(table)


__all__ = ["print_robust"]
