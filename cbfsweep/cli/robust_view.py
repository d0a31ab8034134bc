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


def best_pairs(table: pd.DataFrame, nominal_best: pd.DataFrame) -> pd.DataFrame:
    """Per (scenario, r_o): the robust-best pair's summary and the nominal-best pair's.

    Args:
        table: The robust table (:func:`~cbfsweep.results.robust.robust_table`).
        nominal_best: The rank-1 nominal runs (``scenario_hash``, ``r_o``, ``k1``, ``k2``).

    Returns:
        One row per (scenario_hash, r_o) with ``robust_*`` and ``nominal_*`` columns (κ1, κ2,
        score, safe fraction, worst and CVaR clearance, mean effort); NaN where there is none.
    """
    keys = ["scenario_hash", "r_o"]
    shown = ["k1", "k2", "score", "safe_fraction", "worst_clearance", "cvar_clearance",
             "mean_effort"]  # fmt: skip
    good = table[table["robust_good"] & (table["score"] > 0)]
    robust = good.sort_values(["score", "k1", "k2"], ascending=[False, True, True])
    robust = robust.groupby(keys, sort=True).head(1)[[*keys, *shown]]
    robust = robust.rename(columns={c: f"robust_{c}" for c in shown})
    nominal = nominal_best[[*keys, "k1", "k2"]].merge(
        table.drop(columns=["score"]), on=[*keys, "k1", "k2"], how="left"
    )
    nominal = nominal.rename(columns={c: f"nominal_{c}" for c in shown if c != "score"})
    radii = table[keys].drop_duplicates()
    out = radii.merge(robust, on=keys, how="left").merge(
        nominal[[*keys, *(f"nominal_{c}" for c in shown if c != "score")]], on=keys, how="left"
    )
    return out.sort_values(keys).reset_index(drop=True)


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


__all__ = ["best_pairs", "print_robust"]
