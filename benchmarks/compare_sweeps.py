"""Compare the runs of two sweep databases run by run (``make bench-sweep`` calls it).

Runs are matched on (r_o, κ1, κ2) of one scenario, since run ids change with
SIMULATION_VERSION. For every metric column it prints the largest relative difference
|a − b| / max(|a|, |b|) (with an absolute floor, ``--abs``, for quantities that are zero up to
rounding, such as ``end_error`` of a run that reaches its goal: ~1e-13 m), and it counts the
runs whose outcome (status) differs. Exit code 1 if any metric differs beyond ``--rel`` or any
outcome differs.

    python benchmarks/compare_sweeps.py OLD.sqlite NEW.sqlite [--rel 1e-9] [--abs 1e-12]
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
from pathlib import Path

import numpy as np
import pandas as pd

#: Columns that are not a run's physics.
SKIP = {"run_id", "sweep_id", "scenario_hash", "solver", "created_at", "wall_time_s", "error"}
KEY = ["r_o", "k1", "k2"]


def runs(path: Path) -> pd.DataFrame:
    with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
        return pd.read_sql_query("SELECT * FROM runs", db)


def compare(a: pd.DataFrame, b: pd.DataFrame, rel: float, abs_: float) -> tuple[dict, int, int]:
    """({metric: max relative difference}, runs compared, outcomes that differ)."""
    both = a.merge(b, on=KEY, suffixes=("_a", "_b"))
    out: dict[str, float] = {}
    for column in a.columns:
        if column in SKIP or column in KEY or f"{column}_b" not in both:
            continue
        x, y = both[f"{column}_a"], both[f"{column}_b"]
        if x.isna().all() and y.isna().all():  # e.g. qp_first_failure_t without failures
            out[column] = 0.0
            continue
        if not (pd.api.types.is_numeric_dtype(x) and pd.api.types.is_numeric_dtype(y)):
            out[column] = float((x.astype(str) != y.astype(str)).sum())
            continue
        x, y = x.to_numpy(dtype=float), y.to_numpy(dtype=float)
        same_nan = np.isnan(x) & np.isnan(y)
        scale = np.maximum(np.maximum(np.abs(x), np.abs(y)), abs_ / rel)
        with np.errstate(invalid="ignore"):
            diff = np.where(same_nan, 0.0, np.abs(x - y) / scale)
        diff = np.where(np.isnan(diff), np.inf, diff)  # NaN on one side only
        out[column] = float(diff.max()) if len(diff) else 0.0
    outcome = int((both["status_a"] != both["status_b"]).sum())
    return out, len(both), outcome


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", type=Path)
    parser.add_argument("new", type=Path)
    parser.add_argument("--rel", type=float, default=1e-9)
    parser.add_argument("--abs", type=float, default=1e-12, dest="abs_")
    args = parser.parse_args(argv)
    a, b = runs(args.old), runs(args.new)
    diffs, n, outcome = compare(a, b, args.rel, args.abs_)
    print(f"{n} runs matched on (r_o, k1, k2) ({len(a)} in {args.old}, {len(b)} in {args.new})")
    print(f"outcomes that differ: {outcome}")
    worst = 0.0
    for column, value in diffs.items():
        print(f"  {column:<22s} max relative difference {value:.3g}")
        worst = max(worst, value)
    ok = n == len(a) == len(b) and outcome == 0 and worst <= args.rel
    print("equal within tolerance" if ok else "DIFFERENT")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
