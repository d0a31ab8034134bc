"""``cbfsweep report``: figures render from a real smoke sweep; bad databases are refused."""

from __future__ import annotations

import hashlib
import re
import shutil
from pathlib import Path

import matplotlib.image
import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import Scenario, load_scenario, scenario_hash
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.dataset import grid_gain_range, top_k
from cbfsweep.pipeline.surrogate import FitSettings, fit_model
from cbfsweep.render import report as report_module
from cbfsweep.render import report_figures, report_inputs, report_source, report_writer
from cbfsweep.render.report import ReportSettings, build_report
from cbfsweep.render.report_source import scored_runs
from cbfsweep.render.report_tables import best_table
from cbfsweep.results.store import Store, trajectory_dir

runner = CliRunner()


@pytest.fixture(scope="module")
def report_dir(smoke_db: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report")
    result = runner.invoke(app, ["report", "--db", str(smoke_db), "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def test_every_figure_is_a_non_trivial_png(report_dir: Path):
    pngs = sorted(report_dir.glob("*.png"))
    assert {p.name for p in pngs} >= {"fig1_fixed_gains.png", "fig2_four_gains.png", "heatmaps.png"}
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        image = matplotlib.image.imread(png)
        assert image.shape[0] > 300 and image.shape[1] > 600
        # real content: many distinct colours, not a blank canvas
        assert len(np.unique(image.reshape(-1, image.shape[-1]), axis=0)) > 50


def test_html_references_only_files_that_exist(report_dir: Path):
    html = (report_dir / "index.html").read_text()
    sources = re.findall(r"src='([^']+)'", html)
    assert len(sources) >= 3
    for src in sources:
        assert (report_dir / src).is_file(), src
    markdown = (report_dir / "report.md").read_text()
    for src in re.findall(r"\]\(([^)]+\.png)\)", markdown):
        assert (report_dir / src).is_file()
    assert "Best gains per obstacle radius" in html and "Provenance" in html


def test_tables_agree_with_the_runs(smoke_db: Path):
    with Store.open(smoke_db) as store:
        runs = scored_runs(store)
    best = best_table(runs)
    assert list(best["r_o"]) == sorted(runs["r_o"].unique())
    for row in best.itertuples():
        part = runs[runs["r_o"] == row.r_o]
        assert row.score == part["score"].max()
        assert row.good + row.collided + row.stalled + row.failed == len(part)
        assert row.good > 0 and row.collided > 0 and row.stalled > 0


def test_report_of_a_missing_database_is_refused(tmp_path: Path):
    result = runner.invoke(app, ["report", "--db", str(tmp_path / "no.sqlite"), "--out", "x"])
    assert result.exit_code == 2
    assert result.stderr.count("\n") == 1
    assert not (tmp_path / "no.sqlite").exists()


def test_report_of_an_empty_database_is_refused(tmp_path: Path):
    path = tmp_path / "empty.sqlite"
    Store.create_or_open(path).close()
    before = path.read_bytes()
    result = runner.invoke(app, ["report", "--db", str(path), "--out", str(tmp_path / "r")])
    assert result.exit_code == 2
    assert "no runs" in result.stderr
    assert path.read_bytes() == before


def test_search_and_validation_tables_are_summarised(smoke_db: Path, tmp_path: Path):
    search = tmp_path / "search_compare.csv"
    search.write_text(
        "r_o,strategy,seed,simulations,regret,to_1pct,to_5pct\n"
        "0.1,greedy,0,20,0.00,12,8\n"
        "0.1,random,0,49,0.02,,10\n"
        "0.1,random,1,49,0.04,,30\n"
    )
    validation = tmp_path / "validation.json"
    validation.write_text(
        '{"all_good": true, "radii": [{"r_o": 0.2, "k1": 12.0, "k2": 6.0, "held_out": true,'
        ' "outcome": "good", "good_run": true, "relative_score": 0.97, "best_k1": 15.0,'
        ' "best_k2": 5.0, "metrics": {"min_clearance": 0.01, "ctrl_effort": 1800.0}}]}'
    )
    out = tmp_path / "report"
    result = runner.invoke(
        app,
        [
            "report",
            "--db",
            str(smoke_db),
            "--out",
            str(out),
            "--search",
            str(search),
            "--validation",
            str(validation),
        ],
    )
    assert result.exit_code == 0, result.output
    markdown = (out / "report.md").read_text()
    search_part = markdown.split("## Search strategies against the grid")[1].split("## ")[0]
    rows = [line for line in search_part.splitlines() if line.startswith("| 0.1")]
    assert len(rows) == 2  # one row per (r_o, strategy), seeds aggregated
    random_row = next(r for r in rows if "random" in r)
    assert "| 2 | 49 | 0.03 | 0.04 |" in random_row  # searches, median sims, mean, worst regret
    validation_part = markdown.split("## Held-out validation of the model")[1].split("## ")[0]
    assert "min_clearance" in validation_part and "ctrl_effort" not in validation_part


def _checksums(folder: Path) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.iterdir())
        if p.is_file()
    }


def test_a_report_failing_half_way_leaves_the_previous_one_untouched(
    smoke_db: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    out = tmp_path / "report"
    with Store.open(smoke_db) as store:
        build_report(store, out)
    before = _checksums(out)
    assert "index.html" in before and "fig1_fixed_gains.png" in before

    def other_figure(fig: object, path: Path | str, dpi: int = 120) -> Path:
        Path(path).write_bytes(b"a figure of another database")
        return Path(path)

    def broken_heatmaps(*args: object, **kwargs: object) -> None:
        raise RuntimeError("disk full while drawing the heatmaps")

    monkeypatch.setattr(report_figures, "save", other_figure)
    monkeypatch.setattr(report_module, "figure_heatmaps", broken_heatmaps)
    with Store.open(smoke_db) as store, pytest.raises(RuntimeError, match="disk full"):
        build_report(store, out)
    assert _checksums(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]  # no temporary folder


def test_a_report_replaces_the_previous_one_whole(smoke_db: Path, tmp_path: Path):
    out = tmp_path / "report"
    out.mkdir()
    (out / "index.html").write_text("<html><title>cbfsweep report</title></html>")
    (out / "fig3_predicted.png").write_bytes(b"a figure of an older report")
    with Store.open(smoke_db) as store:
        build_report(store, out)
    assert not (out / "fig3_predicted.png").exists()
    assert (out / "fig1_fixed_gains.png").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_a_folder_of_other_files_is_not_replaced(smoke_db: Path, tmp_path: Path):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    result = runner.invoke(app, ["report", "--db", str(smoke_db), "--out", str(out)])
    assert result.exit_code == 2
    assert result.stderr.startswith("cbfsweep: error:") and result.stderr.count("\n") == 1
    assert [p.name for p in out.iterdir()] == ["mine.txt"]


def _table(report: report_writer.Report, title_start: str) -> pd.DataFrame:
    return next(t for title, _, t in report.tables if title.startswith(title_start))


def test_table_1_is_the_table_dataset_wrote_from_the_stored_scores(smoke_db: Path, tmp_path: Path):
    db = tmp_path / "scored.sqlite"
    shutil.copyfile(smoke_db, db)
    shutil.copytree(trajectory_dir(smoke_db), trajectory_dir(db))
    scored = runner.invoke(app, ["score", "--db", str(db), "--effort", "ctrl_effort_dyn"])
    assert scored.exit_code == 0, scored.output
    csv = tmp_path / "top3.csv"
    written = runner.invoke(app, ["dataset", "--db", str(db), "--top-k", "3", "--out", str(csv)])
    assert written.exit_code == 0, written.output
    with Store.open(db) as store:
        report = build_report(store, tmp_path / "report", ReportSettings(top_k=3))
        runs = scored_runs(store)
    table_1 = _table(report, "Training table")
    pd.testing.assert_frame_equal(
        table_1.reset_index(drop=True), pd.read_csv(csv), check_dtype=False, rtol=1e-12
    )
    markdown = (tmp_path / "report" / "report.md").read_text()
    assert "effort ctrl_effort_dyn" in markdown
    # the figures and the best-gains table use the same stored scores
    best = _table(report, "Best gains")
    assert list(best["score"]) == list(table_1[table_1["rank"] == 1]["score"])
    assert set(runs["score"].round(12)) >= set(table_1["score"].round(12))


def test_an_unscored_database_says_that_table_1_is_not_stored(report_dir: Path):
    markdown = (report_dir / "report.md").read_text()
    assert "Scores: not stored; run `cbfsweep score`" in markdown
    part = markdown.split("## Training table")[1].split("## ")[0]
    assert "not stored; run `cbfsweep score`" in part and "(empty)" in part


def _bad_input(tmp_path: Path, case: str) -> list[str]:
    """The extra arguments of one bad report input (files made in ``tmp_path``)."""
    good_search = tmp_path / "search_compare.csv"
    good_search.write_text("r_o,strategy,seed,simulations,regret\n0.1,greedy,0,20,0.0\n")
    broken = tmp_path / "broken.json"
    broken.write_text('{"all_good": true, "radii": [{"r_o": 0.2,')
    not_validation = tmp_path / "numbers.json"
    not_validation.write_text("[1, 2, 3]")
    not_search = tmp_path / "top5.csv"
    not_search.write_text("r_o,k1,k2,score,rank\n0.1,10,5,0.9,1\n")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(bytes(range(256)))
    regular = tmp_path / "a_file"
    regular.write_text("not a folder")
    not_png = tmp_path / "plot.png"
    not_png.write_text("a text file named .png")
    return {
        "broken validation JSON": ["--validation", str(broken)],
        "validation JSON of another shape": ["--validation", str(not_validation)],
        "search file that is a training table": ["--search", str(not_search)],
        "search file of binary garbage": ["--search", str(binary)],
        "out below a regular file": ["--search", str(good_search), "--out", str(regular / "r")],
        "out under /proc": ["--out", "/proc/cbfsweep-report"],
        "search plot that is not a PNG": ["--search-plot", str(not_png)],
    }[case]


@pytest.mark.parametrize(
    "case",
    [
        "broken validation JSON",
        "validation JSON of another shape",
        "search file that is a training table",
        "search file of binary garbage",
        "out below a regular file",
        "out under /proc",
        "search plot that is not a PNG",
    ],
)
def test_bad_report_inputs_are_refused_before_anything_is_written(
    smoke_db: Path, tmp_path: Path, case: str
):
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    extra = _bad_input(inputs, case)
    out = ["--out", str(tmp_path / "report")] if "--out" not in extra else []
    before = {p: p.read_bytes() for p in sorted(tmp_path.rglob("*")) if p.is_file()}
    db_before = smoke_db.read_bytes()
    result = runner.invoke(app, ["report", "--db", str(smoke_db), *out, *extra])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("cbfsweep: error:") and result.stderr.count("\n") == 1
    after = {p: p.read_bytes() for p in sorted(tmp_path.rglob("*")) if p.is_file()}
    assert after == before
    assert sorted(tmp_path.iterdir()) == [inputs]
    assert not Path("/proc/cbfsweep-report").exists()
    assert smoke_db.read_bytes() == db_before


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(content=st.binary(max_size=200), suffix=st.sampled_from([".json", ".csv"]))
def test_arbitrary_validation_or_search_files_are_refused_or_read(
    tmp_path: Path, content: bytes, suffix: str
):
    path = tmp_path / f"input{suffix}"
    path.write_bytes(content)
    for reader in (report_inputs.read_validation_table, report_inputs.read_search_table):
        try:
            table = reader(path)
        except ConfigError as exc:
            assert "\n" not in str(exc)
        else:  # accepted only with the columns the report needs, as numbers
            assert {"r_o"} <= set(table.columns) and not table.empty


def test_figure_2_is_titled_with_the_radius_it_draws(smoke_db: Path, report_dir: Path):
    with Store.open(smoke_db) as store:
        radii = sorted(scored_runs(store)["r_o"].unique())
    drawn = min(radii, key=lambda r: abs(r - 0.2))
    markdown = (report_dir / "report.md").read_text()
    heading = next(line for line in markdown.splitlines() if line.startswith("## Figure 2"))
    assert heading == f"## Figure 2 — r_o = {drawn:g} m, four gain pairs"
    caption = markdown.split(heading)[1].split("## ")[0]
    assert f"r_o = {drawn:g} m:" in caption


def test_report_help_names_commands_that_exist():
    help_text = " ".join(runner.invoke(app, ["report", "--help"]).output.replace("│", " ").split())
    assert "validate --out" not in help_text
    assert "validate --json" in help_text
    assert "--json" in runner.invoke(app, ["validate", "--help"]).output


@pytest.fixture(scope="module")
def two_scenario_db(smoke_db: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The smoke database plus 2 runs of another scenario (short, obstacle out of the way)."""
    folder = tmp_path_factory.mktemp("two_scenarios")
    db = folder / "two.sqlite"
    shutil.copyfile(smoke_db, db)
    shutil.copytree(trajectory_dir(smoke_db), trajectory_dir(db))
    other = folder / "other.toml"
    other.write_text(
        '[grid]\nname = "tiny"\nr_o = [0.1, 0.3]\nk1 = [10.0]\nk2 = [10.0]\n\n'
        "[scenario]\nt_move = 2.0\nt_end = 2.5\nobstacle_offset = [0.0, 0.0, 5.0]\n"
    )
    result = runner.invoke(app, ["run", "--grid", str(other), "--db", str(db), "--jobs", "1"])
    assert result.exit_code == 0, result.output
    return db, other


def _flat(text: str) -> str:
    return " ".join(text.split())


def test_the_report_draws_the_scenario_it_is_given_and_says_which(
    two_scenario_db: tuple[Path, Path], tmp_path: Path
):
    db, other = two_scenario_db
    other_hash = scenario_hash(load_scenario(other))
    default_hash = scenario_hash(Scenario())
    out = tmp_path / "other"
    result = runner.invoke(
        app, ["report", "--db", str(db), "--out", str(out), "--scenario", str(other)]
    )
    assert result.exit_code == 0, result.output
    line = _flat(result.stdout)
    assert f"Scenario: {other_hash} (2 runs; differs from the default scenario in" in line
    assert "t_move = 2.0, t_end = 2.5, obstacle_offset = [0.0, 0.0, 5.0]" in line
    markdown = (out / "report.md").read_text()
    assert f"Scenario: {other_hash} (2 runs;" in markdown
    assert "The database holds 1 more" in markdown
    with Store.open(db) as store:
        assert set(scored_runs(store, other_hash)["r_o"]) == {0.1, 0.3}
    best = markdown.split("## Best gains per obstacle radius")[1].split("## ")[0]
    assert "| 0.1 | 10 | 10 |" in best and "| 0.3 | 10 | 10 |" in best  # its runs, not smoke's

    by_hash = tmp_path / "default"
    result = runner.invoke(
        app, ["report", "--db", str(db), "--out", str(by_hash), "--scenario-hash", default_hash]
    )
    assert result.exit_code == 0, result.output
    assert f"Scenario: {default_hash} (18 runs; the default scenario)" in _flat(result.stdout)


def test_the_default_scenario_of_a_report_is_the_largest_and_is_named(
    two_scenario_db: tuple[Path, Path],
):
    db, _ = two_scenario_db
    with Store.open(db) as store:
        assert report_source.choose_scenario(store) == scenario_hash(Scenario())


@pytest.mark.parametrize("case", ["both", "unknown hash", "unknown file"])
def test_a_scenario_that_cannot_be_drawn_is_refused(
    two_scenario_db: tuple[Path, Path], tmp_path: Path, case: str
):
    db, other = two_scenario_db
    elsewhere = tmp_path / "elsewhere.toml"
    elsewhere.write_text("[scenario]\nr_pad = 0.06\n")
    extra = {
        "both": ["--scenario-hash", scenario_hash(Scenario()), "--scenario", str(other)],
        "unknown hash": ["--scenario-hash", "0123456789abcdef"],
        "unknown file": ["--scenario", str(elsewhere)],
    }[case]
    out = tmp_path / "report"
    result = runner.invoke(app, ["report", "--db", str(db), "--out", str(out), *extra])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("cbfsweep: error:") and result.stderr.count("\n") == 1
    if case != "both":
        assert scenario_hash(Scenario()) in result.stderr  # the available ones are listed
        assert scenario_hash(load_scenario(other)) in result.stderr
    assert not out.exists()


@pytest.fixture(scope="module")
def three_models(smoke_db: Path, tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """mlp (the paper's), gp and interp models trained on the scored smoke sweep."""
    folder = tmp_path_factory.mktemp("models")
    db = folder / "scored.sqlite"
    shutil.copyfile(smoke_db, db)
    shutil.copytree(trajectory_dir(smoke_db), trajectory_dir(db))
    assert runner.invoke(app, ["score", "--db", str(db)]).exit_code == 0
    with Store.open(db) as store:
        table = top_k(store, 3)
        gain_range = grid_gain_range(store)
    paths = []
    for kind, name in (("mlp", "gains"), ("gp", "gains_gp"), ("interp", "gains_interp")):
        model = fit_model(table, FitSettings(kind), gain_range=gain_range, scenario=Scenario())
        paths.append(model.save(folder / f"{name}.skops"))
    return paths


def test_several_models_are_compared_and_the_first_is_figure_3(
    smoke_db: Path, three_models: list[Path], tmp_path: Path
):
    out = tmp_path / "report"
    models = [arg for path in three_models for arg in ("--model", str(path))]
    result = runner.invoke(
        app,
        [
            "report",
            "--db",
            str(smoke_db),
            "--out",
            str(out),
            "--predicted-radii",
            "0.1,0.3",
            *models,
        ],
    )
    assert result.exit_code == 0, result.output
    markdown = (out / "report.md").read_text()
    assert "gains predicted by the mlp model" in result.stdout
    assert (out / "fig3_predicted.png").is_file() and (out / "fig4_models.png").is_file()
    headings = [line for line in markdown.splitlines() if line.startswith("## ")]
    assert len(headings) == len(set(headings)), headings
    assert "## Gain models compared: κ1 and κ2 against r_o" in headings
    compared = markdown.split("## Gain models compared: their gains simulated")[1].split("## ")[0]
    rows = [line for line in compared.splitlines() if line.startswith("| ") and "---" not in line]
    header, body = rows[0], rows[1:]
    assert "| model | file | r_o | k1 | k2 |" in header and "score" in header
    assert [r.split(" | ")[0].strip("| ") for r in body] == ["mlp"] * 2 + ["gp"] * 2 + [
        "interp"
    ] * 2
    assert [r.split(" | ")[1] for r in body[::2]] == [
        "gains.skops",
        "gains_gp.skops",
        "gains_interp.skops",
    ]
    # the mlp rows are Figure 3's runs, not a second simulation with other numbers
    figure_3 = markdown.split("## Runs with predicted gains")[1].split("## ")[0]
    for row in body[:2]:
        r_o, k1, k2 = row.split(" | ")[2:5]
        assert f"| {r_o} | {k1} | {k2} |" in figure_3


def test_one_model_gives_figure_3_and_no_comparison(
    smoke_db: Path, three_models: list[Path], tmp_path: Path
):
    out = tmp_path / "report"
    result = runner.invoke(
        app,
        [
            "report",
            "--db",
            str(smoke_db),
            "--out",
            str(out),
            "--model",
            str(three_models[1]),
            "--predicted-radii",
            "0.1,0.3",
        ],
    )
    assert result.exit_code == 0, result.output
    markdown = (out / "report.md").read_text()
    assert (out / "fig3_predicted.png").is_file() and not (out / "fig4_models.png").exists()
    assert "Gain models compared" not in markdown
    assert "The gp model's gains for r_o = 0.1, 0.3 m" in markdown


def test_a_model_of_another_scenario_is_refused_before_anything_is_written(
    two_scenario_db: tuple[Path, Path], three_models: list[Path], tmp_path: Path
):
    db, other = two_scenario_db
    out = tmp_path / "report"
    result = runner.invoke(
        app,
        [
            "report",
            "--db",
            str(db),
            "--out",
            str(out),
            "--scenario",
            str(other),
            "--model",
            str(three_models[0]),
        ],
    )
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("cbfsweep: error:") and result.stderr.count("\n") == 1
    assert not out.exists()


def test_a_report_folder_that_holds_the_database_is_not_replaced(smoke_db: Path, tmp_path: Path):
    folder = tmp_path / "report"
    folder.mkdir()
    db = folder / "smoke.sqlite"
    shutil.copyfile(smoke_db, db)
    shutil.copytree(trajectory_dir(smoke_db), trajectory_dir(db))
    (folder / "index.html").write_text("<html><title>cbfsweep report</title></html>")
    before = _checksums(folder)
    result = runner.invoke(app, ["report", "--db", str(db), "--out", str(folder)])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("cbfsweep: error:") and result.stderr.count("\n") == 1
    assert _checksums(folder) == before and trajectory_dir(db).is_dir()
