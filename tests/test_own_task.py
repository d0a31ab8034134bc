"""docs/own_task.md shows three new tasks going from a scenario file to tuned gains in four
commands; the best gains it prints per radius must be what those commands give."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app

ROOT = Path(__file__).resolve().parent.parent
PAGE = (ROOT / "docs" / "own_task.md").read_text(encoding="utf-8")
EXAMPLES = ("ur5_waypoints", "ur10_cartesian", "panda_file")
runner = CliRunner()


def _documented_best(example: str) -> dict[float, tuple[float, float]]:
    """The (κ1, κ2) of the best run per r_o in the page's score table of ``example``."""
    section = PAGE.split(f"$ cbfsweep score --db {example}.sqlite")[1].split("$ cbfsweep")[0]
    rows = re.findall(r"^\s+([\d.]+)\s+\d+.*\((\d+), (\d+)\)", section, re.MULTILINE)
    return {float(r): (float(a), float(b)) for r, a, b in rows}


@pytest.mark.parametrize("example", EXAMPLES)
def test_the_page_shows_what_the_four_commands_give(example: str, tmp_path: Path):
    scenario = str(ROOT / "docs" / "motions" / f"{example}.toml")
    db = str(tmp_path / "task.sqlite")
    grid = str(ROOT / "docs" / "grids" / "first_look.toml")
    preview = runner.invoke(
        app, ["preview", "--scenario", scenario, "--r-o", "0.15", "--out",
              str(tmp_path / "setup.png"), "--json"],
    )  # fmt: skip
    assert preview.exit_code == 0, preview.output
    ran = runner.invoke(app, ["run", "--grid", grid, "--scenario", scenario, "--db", db])
    assert ran.exit_code == 0, ran.output
    scored = json.loads(runner.invoke(app, ["score", "--db", db, "--json"]).stdout)
    best = {row["r_o"]: (row["k1"], row["k2"]) for row in scored["radii"]}
    assert best == _documented_best(example) and len(best) == 2
    k1, k2 = best[0.15]
    out = tmp_path / "gains.json"
    exported = runner.invoke(
        app, ["export-gains", "--k1", str(k1), "--k2", str(k2), "--scenario", scenario,
              "--out", str(out)],
    )  # fmt: skip
    assert exported.exit_code == 0, exported.output
    assert (json.loads(out.read_text())["k1"], json.loads(out.read_text())["k2"]) == (k1, k2)
