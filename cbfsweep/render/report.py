"""The report of a sweep: the paper's figures and tables as PNG files, HTML and Markdown.

Everything is derived from a results database (and, optionally, a trained gain model, a
validation table and a search comparison written by their commands). :func:`build_report`
puts the report together from its parts:

- :mod:`cbfsweep.render.report_inputs` reads and checks the optional input files;
- :mod:`cbfsweep.render.report_source` chooses the scenario drawn and the scores shown;
- :mod:`cbfsweep.render.report_figures` draws the figures, :mod:`cbfsweep.render.report_tables`
builds
  the tables;
- :mod:`cbfsweep.render.report_writer` writes ``report.md`` and ``index.html`` and puts the folder
in
  place whole or not at all.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..core.config import RunSpec, Scenario
from ..core.simulate import Simulator
from ..exceptions import ScenarioError
from ..pipeline.surrogate import GainModel
from ..results.store import Store
from .report_arm import add_whole_arm
from .report_family import build_family_report
from .report_figures import (
    figure_1_absent,
    figure_2_radius,
    figure_fixed_gains,
    figure_four_gains,
    figure_heatmaps,
    figure_model_gains,
    figure_predicted,
    predicted_runs,
)
from .report_inputs import ReportInputs, read_inputs
from .report_preview import add_setup
from .report_robust import add_robustness
from .report_source import choose_scenario, scenario_note, score_source, scored_runs
from .report_tables import (
    best_table,
    model_comparison,
    provenance_table,
    search_summary,
    training_table,
    validation_summary,
)
from .report_writer import Figure, Report, check_out_dir, write_pages, write_whole

Progress = Callable[[str], None]


@dataclass(frozen=True)
class ReportSettings:
    """What a report shows besides the database: its optional input files, its scenario and
    the sizes of its tables and figures.

    Attributes:
        model: One model file or several: the first is the paper's Figure 3; with more than
            one, a section compares them (:func:`model_comparison`, :func:`figure_model_gains`).
        validation: The rows of ``cbfsweep validate --json``, as a file.
        search: The ``search_compare.csv`` of ``cbfsweep compare-search`` (one row per search).
        search_plot: Its figure (PNG).
        top_k: Runs per r_o in the training table.
        predicted_radii: The radii [m] of the model's predicted runs (Figure 3).
        scenario_hash: The scenario drawn (None: see :func:`choose_scenario`).
        scenario_file: A scenario TOML whose hash names the scenario drawn.
    """

    model: Path | Sequence[Path] | None = None
    validation: Path | None = None
    search: Path | None = None
    search_plot: Path | None = None
    top_k: int = 5
    predicted_radii: tuple[float, ...] = (0.12, 0.45)
    scenario_hash: str | None = None
    scenario_file: Path | None = None


def build_report(
    store: Store,
    out_dir: Path | str,
    settings: ReportSettings | None = None,
    *,
    progress: Progress | None = None,
    family: Path | None = None,
) -> Report:
    """Write the figures, ``index.html`` and ``report.md`` of ``store`` into ``out_dir``.

    With ``family`` (a folder that ``make family`` wrote), the report is the family's instead
    (:mod:`cbfsweep.render.report_family`; ``settings`` are not used).

    The report draws one scenario of the database: see :func:`choose_scenario`; ``settings``
    names its optional inputs (None: none, the defaults of :class:`ReportSettings`).
    ``progress`` is called with a short message before each part.

    The report is built in a temporary sibling folder and replaces ``out_dir`` only when
    complete; on any failure ``out_dir`` is left as it was.

    Raises:
        ConfigError: ``out_dir`` cannot hold a report, or cannot be written; an input table
            or plot is not what its command writes (checked before anything is written).
        ModelError: ``model`` is not a cbfsweep gain model.
        StoreError: The database has no runs, or not the runs a figure needs.
    """
    if family is not None:
        return build_family_report(store, out_dir, family)
    settings = settings if settings is not None else ReportSettings()
    inputs = read_inputs(settings.model, settings.validation, settings.search, settings.search_plot)
    key = choose_scenario(store, settings.scenario_hash, settings.scenario_file)
    drawn = store.scenario(key)
    for _, gain_model in inputs.models:
        gain_model.scenario_for(drawn, source=f"the report's scenario {key}")
    out = check_out_dir(out_dir, keep=(store.path, store.trajectory_dir))
    return write_whole(
        out,
        lambda staging: _write_report(
            store,
            staging,
            inputs,
            key,
            top_k=settings.top_k,
            predicted_radii=settings.predicted_radii,
            progress=progress,
        ),
        shown=out_dir,
    )


def _write_report(
    store: Store,
    out: Path,
    inputs: ReportInputs,
    key: str,
    top_k: int,
    predicted_radii: tuple[float, ...],
    progress: Progress | None,
) -> Report:
    """Write every file of the report into the (new, empty) folder ``out``."""
    say = progress or (lambda _msg: None)
    runs = scored_runs(store, key)
    scenario: Scenario = store.scenario(key)
    solver = str(runs["solver"].iloc[0])
    sim = Simulator(scenario, solver)
    report = Report(out, scenario_hash=key, scenario_note=scenario_note(store, key))
    report.notes += [report.scenario_note, score_source(store).note]
    say("setup: the nominal path and the obstacles")
    add_setup(report, sim, runs)

    absent = figure_1_absent(runs)
    if absent:
        report.notes.append(absent)
    else:
        say("figure 1: fixed gains, two obstacle sizes")
        caption = figure_fixed_gains(store, runs, sim, out / "fig1_fixed_gains.png")
        report.figures.append(
            Figure("fig1_fixed_gains.png", "Figure 1 — one gain pair, two obstacles", caption)
        )
    r_o = figure_2_radius(runs)
    if r_o is None:
        report.notes.append(
            "Figure 2 (the best run and other gain pairs at r_o = 0.2 m or the nearest radius "
            "with a good run) is not drawn: no grid run of this scenario is good."
        )
    else:
        say(f"figure 2: gain pairs at r_o = {r_o:g} m")
        title, caption = figure_four_gains(store, runs, sim, out / "fig2_four_gains.png", r_o)
        report.figures.append(Figure("fig2_four_gains.png", f"Figure 2 — {title}", caption))
    source = score_source(store)
    training, training_caption = training_table(store, key, top_k)
    if inputs.models:
        _add_models(report, inputs.models, sim, training, predicted_radii, source.effort, say)
    say("score heatmaps")
    caption = figure_heatmaps(runs, out / "heatmaps.png")
    report.figures.append(
        Figure("heatmaps.png", "Score over κ1 × κ2, per obstacle radius", caption)
    )
    report.tables.append(
        (
            "Best gains per obstacle radius",
            "Best good run per r_o by score (ties: smaller κ1, then κ2) and the outcome counts.",
            best_table(runs),
        )
    )
    report.tables.append((f"Training table (top {top_k} per r_o)", training_caption, training))
    say("whole-arm safety")
    add_whole_arm(report, store, runs, sim)
    add_robustness(report, store, key)
    _add_inputs(report, inputs)
    report.tables.append(("Provenance", "Sweeps stored in the database.", provenance_table(store)))
    write_pages(report, store.path)
    return report


def _runnable_radii(report: Report, sim: Simulator, radii: tuple[float, ...]) -> tuple[float, ...]:
    """The radii of Figure 3 that the scenario can run: a radius whose obstacle contains the
    start pose (a small robot's, at the default 0.45 m) is left out with a note."""
    kept, refused = [], []
    for r_o in radii:
        try:
            sim.check(RunSpec(r_o, 1.0, 1.0))
        except ScenarioError:
            refused.append(r_o)
        else:
            kept.append(r_o)
    if refused:
        which = ", ".join(f"{r:g}" for r in refused)
        report.notes.append(
            f"Figure 3 leaves out r_o = {which} m: the obstacle would contain this scenario's "
            "start pose (give other radii with --predicted-radii)."
            + ("" if kept else " No radius is left, so Figure 3 is not drawn.")
        )
    return tuple(kept)


def _add_models(
    report: Report,
    models: Sequence[tuple[Path, GainModel]],
    sim: Simulator,
    training: pd.DataFrame,
    predicted_radii: tuple[float, ...],
    effort: str,
    say: Progress,
) -> None:
    """Figure 3 (the first model) and, with several models, their comparison."""
    first_path, first = models[0]
    predicted_radii = _runnable_radii(report, sim, predicted_radii)
    if not predicted_radii:
        return
    say(f"figure 3: gains predicted by the {first.kind} model")
    first_runs = predicted_runs(first, sim, predicted_radii)
    caption, predicted = figure_predicted(
        first, sim, report.out_dir / "fig3_predicted.png", predicted_radii, first_runs
    )
    report.figures.append(
        Figure("fig3_predicted.png", "Figure 3 — predicted gains in the loop", caption)
    )
    report.tables.append(
        ("Runs with predicted gains", f"The {len(predicted)} runs of Figure 3.", predicted)
    )
    if len(models) > 1:
        compared = [(first_path, first, first_runs)]
        for path, gain_model in models[1:]:
            say(f"comparison: gains predicted by the {gain_model.kind} model")
            compared.append((path, gain_model, predicted_runs(gain_model, sim, predicted_radii)))
        figure_model_gains(compared, training, report.out_dir / "fig4_models.png", sim.scenario)
        kinds = ", ".join(f"{m.kind} ({p.name})" for p, m, _ in compared)
        report.figures.append(
            Figure(
                "fig4_models.png",
                "Gain models compared: κ1 and κ2 against r_o",
                f"κ1 and κ2 against r_o as each model predicts them ({kinds}; the first, "
                f"{first.kind}, is the paper's model of Figure 3), clipped to the grid's gain "
                "range, with Table 1's best gains per r_o as black dots. Markers are the "
                f"predictions at r_o = {', '.join(f'{r:g}' for r in predicted_radii)} m, "
                "simulated as in Figure 3: filled when the run was good, × when not.",
            )
        )
        report.tables.append(
            (
                "Gain models compared: their gains simulated",
                "Each model's gains at the radii of Figure 3, simulated in the report's "
                "scenario. Each model file also holds its leave-one-radius-out CV "
                "(`metadata.cv`), an error against the training table; here the models "
                f"are compared in the loop: score is the paper's score ({effort}) normalised "
                "among the compared models' runs at the same r_o (1 = the least effort and the "
                "closest tracking of them; 0 = not a good run).",
                model_comparison(compared, effort),
            )
        )


def _add_inputs(report: Report, inputs: ReportInputs) -> None:
    """The sections of the other commands' outputs: search comparison, validation."""
    if inputs.search is not None:
        table = search_summary(inputs.search)
        report.tables.append(
            (
                "Search strategies against the grid",
                "Simulations spent and best score found relative to the grid's best (oracle mode).",
                table,
            )
        )
    if inputs.search_plot is not None:
        shutil.copyfile(inputs.search_plot, report.out_dir / "search_compare.png")
        report.figures.append(
            Figure(
                "search_compare.png",
                "Search: best score so far vs simulations",
                "Each strategy's best score found (relative to the grid's best) against the "
                "number of "
                "simulations spent; the grid needs all its runs per radius.",
            )
        )
    if inputs.validation is not None:
        table = validation_summary(inputs.validation)
        report.tables.append(
            (
                "Held-out validation of the model",
                "The model's gains simulated at radii outside the training grid.",
                table,
            )
        )
