"""The paper scenario's numbers do not move: three reference runs, metric by metric.

``tests/data/paper_cells.json`` holds the metrics of three paper-scenario runs as of the
version that reproduced the paper (SIMULATION_VERSION 2): one good run at each of a small,
the middle and the largest radius, with the end effector going around the obstacle. A refactor
or a new feature must not move them; a deliberate change bumps SIMULATION_VERSION and says
why (docs/performance.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cbfsweep.core.config import RunSpec
from cbfsweep.core.simulate import Simulator

CELLS = json.loads((Path(__file__).parent / "data" / "paper_cells.json").read_text())["runs"]


@pytest.mark.parametrize("cell", CELLS, ids=lambda c: f"r_o={c['r_o']}-k=({c['k1']},{c['k2']})")
def test_paper_cell_is_unchanged(simulator: Simulator, cell: dict[str, float | str]):
    result = simulator.run(RunSpec(float(cell["r_o"]), float(cell["k1"]), float(cell["k2"])))
    metrics = result.metrics.as_dict()
    assert result.metrics.outcome == cell["outcome"]
    for name, expected in cell.items():
        if name in ("r_o", "k1", "k2", "outcome"):
            continue
        assert metrics[name] == pytest.approx(expected, rel=1e-9, abs=1e-12), name
