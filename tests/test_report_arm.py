"""The report's whole-arm section: its counts follow the stored metrics, its figures draw."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from cbfsweep.render.report import build_report
from cbfsweep.render.report_arm import arm_safety_table
from cbfsweep.results.store import Store


def test_whole_arm_section_counts_what_is_stored(smoke_db: Path, tmp_path: Path):
    with Store.open(smoke_db, read_only=True) as store:
        runs = store.runs_frame()
        report = build_report(store, tmp_path / "report")
    table = arm_safety_table(runs)
    good = runs[runs["status"] == "good"]
    assert table["good runs"].sum() == len(good)
    for row in table.itertuples(index=False):
        part = good[np.isclose(good["r_o"], row[0])]
        assert row[2] == int((part["min_clearance_mesh"] < 0).sum())
        assert row[4] == part["min_clearance_mesh"].min()
    titles = [t for t, _, _ in report.tables]
    assert "Whole-arm safety per obstacle radius" in titles
    names = {f.file for f in report.figures}
    assert {"arm_closest.png", "arm_clearance.png"} <= names
    for name in ("arm_closest.png", "arm_clearance.png"):
        assert (tmp_path / "report" / name).stat().st_size > 10_000


def test_runs_without_mesh_metrics_are_said_to_be_unmeasured():
    runs = pd.DataFrame(
        {
            "status": ["good", "good", "collided"],
            "r_o": [0.2, 0.2, 0.2],
            "min_clearance_mesh": [math.nan, math.nan, math.nan],
            "collided_arm": [False, True, True],
        }
    )
    table = arm_safety_table(runs)
    assert table.loc[0, "good runs"] == 2 and table.loc[0, "a body sphere collides"] == 1
    assert table.loc[0, "mesh enters an obstacle"] is None
