"""``cbfsweep report`` says only what its data shows: one radius, no good run at 0.2 m, none at
all, the same outcome at both radii; a heatmap title that fits; headings that are unique."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import matplotlib.figure
import pandas as pd
import pytest
from model_db import FakeRun, build_db
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.render import report_figures

runner = CliRunner()


def _report(db: Path, out: Path) -> tuple[str, str]:
    """``cbfsweep report`` of ``db`` into ``out`` (exit 0): its Markdown and HTML."""
    result = runner.invoke(app, ["report", "--db", str(db), "--out", str(out)])
    assert result.exit_code == 0, result.output
    return (out / "report.md").read_text(), (out / "index.html").read_text()


def _headings(markdown: str, html: str) -> list[str]:
    """The section headings of the Markdown, after checking the HTML has the same ones."""
    md = [line[3:] for line in markdown.splitlines() if line.startswith("## ")]
    h2 = re.findall(r"<h2>(.*?)</h2>", html)
    assert len(h2) == len(md)
    return md


def _duplicates(headings: list[str]) -> list[str]:
    return [name for name, count in Counter(headings).items() if count > 1]


def _section(markdown: str, heading_start: str) -> str:
    return markdown.split(f"## {heading_start}")[1].split("\n## ")[0]


def _gains(r_o: float, status: dict[tuple[float, float], str]) -> list[FakeRun]:
    """Runs at ``r_o`` over κ1, κ2 ∈ {1, 10, 30}: ``status`` of each gain pair, else collided."""
    return [
        FakeRun(r_o, k1, k2, status.get((k1, k2), "collided"), ctrl_effort=1800.0 + k1 + k2)
        for k1 in (1.0, 10.0, 30.0)
        for k2 in (1.0, 10.0, 30.0)
    ]


GOOD = {(10.0, 10.0): "good", (30.0, 10.0): "good", (30.0, 30.0): "good", (1.0, 30.0): "stalled"}


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
def test_a_one_radius_report_has_no_figure_1_and_says_why(tmp_path: Path):
    db = build_db(tmp_path / "one.sqlite", _gains(0.3, GOOD))
    markdown, html = _report(db, tmp_path / "report")
    headings = _headings(markdown, html)
    assert not any(h.startswith("Figure 1") for h in headings)
    assert not (tmp_path / "report" / "fig1_fixed_gains.png").exists()
    assert "smallest" not in markdown and "largest" not in markdown
    assert "right for one obstacle size" not in markdown
    assert (
        "Figure 1 (one gain pair at two obstacle radii) is not drawn: the grid runs of this "
        "scenario have one radius, r_o = 0.3 m." in markdown
    )
    assert _duplicates(headings) == []
    heatmap = _section(markdown, "Score over κ1 × κ2")
    assert "as r_o grows" not in heatmap and "one radius, r_o = 0.3 m" in heatmap
    figure_2 = next(h for h in headings if h.startswith("Figure 2"))
    assert figure_2 == "Figure 2 — r_o = 0.3 m, two gain pairs"  # the best, one collided


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
def test_a_database_without_a_good_run_at_0_2_m_draws_figure_2_where_one_is(tmp_path: Path):
    runs = _gains(0.2, {(1.0, 30.0): "stalled"}) + _gains(0.4, {(10.0, 10.0): "good"})
    db = build_db(tmp_path / "nogood.sqlite", runs)
    markdown, html = _report(db, tmp_path / "report")
    headings = _headings(markdown, html)
    assert "Figure 2 — r_o = 0.4 m, two gain pairs" in headings  # the best and one collided
    figure_2 = _section(markdown, "Figure 2")
    assert "best: κ1=10, κ2=10" in figure_2 and "collides:" in figure_2
    assert "the conservative ones" not in figure_2 and "no conservative pair is drawn" in figure_2
    assert _duplicates(headings) == []


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
def test_a_database_without_any_good_run_has_no_figure_2_and_says_why(tmp_path: Path):
    db = build_db(tmp_path / "bad.sqlite", _gains(0.2, {}) + _gains(0.4, {(1.0, 30.0): "stalled"}))
    markdown, html = _report(db, tmp_path / "report")
    headings = _headings(markdown, html)
    assert not any(h.startswith("Figure 2") for h in headings)
    assert "Figure 2 (the best run and other gain pairs at r_o = 0.2 m" in markdown
    assert "is not drawn: no grid run of this scenario is good." in markdown
    assert any(h.startswith("Figure 1") for h in headings)  # two radii, the same gains
    assert _duplicates(headings) == []


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
def test_figure_1_claims_gains_differ_only_when_its_pair_does(tmp_path: Path):
    same = {(10.0, 10.0): "good", (30.0, 30.0): "stalled"}
    db = build_db(tmp_path / "same.sqlite", _gains(0.1, same) + _gains(0.3, same))
    markdown, _ = _report(db, tmp_path / "report")
    caption = _section(markdown, "Figure 1")
    assert "right for one obstacle size are not for another" not in caption
    assert "Each of the 9 gain pairs simulated at both radii has the same outcome" in caption
    assert "(r_o = 0.1 m, good)" in caption and "(r_o = 0.3 m, good)" in caption


@pytest.mark.parametrize("radii", [1, 2, 3, 5])
def test_the_heatmap_title_fits_in_its_figure(radii: int, monkeypatch: pytest.MonkeyPatch):
    saved: list[matplotlib.figure.Figure] = []
    monkeypatch.setattr(report_figures, "save", lambda fig, path: saved.append(fig))
    runs = pd.DataFrame(
        [
            {"r_o": 0.1 * (i + 1), "k1": k1, "k2": k2, "score": k1 / 30, "status": "good"}
            for i in range(radii)
            for k1 in (1.0, 10.0, 30.0)
            for k2 in (1.0, 10.0)
        ]
    )
    report_figures.figure_heatmaps(runs, Path("unused.png"))
    (fig,) = saved
    fig.canvas.draw()
    title = fig.get_suptitle()
    assert title.startswith("Score over the gain grid")
    box = fig._suptitle.get_window_extent()  # type: ignore[union-attr]
    assert box.x0 >= 0 and box.x1 <= fig.bbox.width and box.y1 <= fig.bbox.height


@pytest.mark.slow
def test_a_swept_one_radius_database_gives_a_report_true_to_it(tmp_path: Path):
    """The real commands: ``run`` of a one-radius grid, ``score``, ``report``."""
    grid = tmp_path / "one.toml"
    grid.write_text('[grid]\nname = "one-radius"\nr_o = [0.3]\nk1 = [10, 30]\nk2 = [1, 10]\n')
    db = tmp_path / "one.sqlite"
    swept = runner.invoke(app, ["run", "--grid", str(grid), "--db", str(db), "--jobs", "1"])
    assert swept.exit_code == 0, swept.output
    assert runner.invoke(app, ["score", "--db", str(db)]).exit_code == 0
    markdown, html = _report(db, tmp_path / "report")
    headings = _headings(markdown, html)
    assert _duplicates(headings) == []
    assert not any(h.startswith("Figure 1") for h in headings)
    assert "Figure 1 (one gain pair at two obstacle radii) is not drawn" in markdown
    assert "smallest" not in markdown
    assert any(h.startswith("Figure 2 — r_o = 0.3 m") for h in headings)
