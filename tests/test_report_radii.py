"""The report's Figure 3 leaves out a radius the scenario cannot run (its obstacle would hold
the start pose), with a note, instead of failing the whole report."""

from __future__ import annotations

from pathlib import Path

from cbfsweep.core.config import scenario_from_dict
from cbfsweep.core.simulate import Simulator
from cbfsweep.render.report import _runnable_radii
from cbfsweep.render.report_writer import Report


def test_a_radius_whose_obstacle_holds_the_start_pose_is_left_out(tmp_path: Path):
    panda = Simulator(scenario_from_dict({"robot": "panda"}))
    report = Report(tmp_path)
    assert _runnable_radii(report, panda, (0.12, 0.45)) == (0.12,)
    assert len(report.notes) == 1 and "leaves out r_o = 0.45 m" in report.notes[0]
    ur10 = Simulator(scenario_from_dict({}))
    quiet = Report(tmp_path)
    assert _runnable_radii(quiet, ur10, (0.12, 0.45)) == (0.12, 0.45) and not quiet.notes
    none = Report(tmp_path)
    assert _runnable_radii(none, panda, (0.45,)) == () and "not drawn" in none.notes[0]
