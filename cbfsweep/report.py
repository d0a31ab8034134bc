"""The report of a sweep: the paper's figures and tables as PNG files, HTML and Markdown.

Everything is derived from a results database (and, optionally, a trained gain model, a
validation table and a search comparison written by their commands). Figures use matplotlib's
Agg backend; the HTML references only files written next to it.

A report is written whole or not at all: into a temporary sibling folder
(``.NAME.tmp-PID``), which replaces the previous report only when every file is complete
(the old folder is renamed away, the new one renamed in, the old one deleted). A failure leaves
the previous report as it was and no temporary folder behind.
"""

from __future__ import annotations

import html
import json
import logging
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd

from .barriers import SphereObstacle
from .config import RunSpec, Scenario
from .dataset import resolve_scenario_hash, scenario_differences
from .dataset import top_k as stored_top_k
from .exceptions import ConfigError, StoreError
from .figures import GainCurve, PathCurve, draw_gain_curves, draw_paths, plt, save
from .score import ranked_runs, score_frame
from .simulate import RunResult, Simulator
from .store import Store, _process_alive
from .surrogate import GainModel, GainPrediction

logger = logging.getLogger(__name__)

Progress = Callable[[str], None]

STATUS_FILL = {
    "collided": "#e8837f",
    "stalled": "#f4c36b",
    "failed": "#bbbbbb",
    "diverged": "#bbbbbb",
}
STATUS_MARK = {"collided": "×", "stalled": "s", "failed": "!", "diverged": "!"}


@dataclass(frozen=True)
class Figure:
    """A figure of the report: file name (in the report folder), title and caption."""

    file: str
    title: str
    caption: str


@dataclass
class Report:
    """What :func:`build_report` wrote."""

    out_dir: Path
    scenario_hash: str = ""  #: the scenario drawn
    scenario_note: str = ""  #: its hash, runs and the fields that differ from the default
    figures: list[Figure] = field(default_factory=list)
    tables: list[tuple[str, str, pd.DataFrame]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  #: shown under the title

    @property
    def index_html(self) -> Path:
        return self.out_dir / "index.html"

    @property
    def report_md(self) -> Path:
        return self.out_dir / "report.md"


def _pick_scenario(runs: pd.DataFrame) -> str:
    counts = runs["scenario_hash"].value_counts()
    if len(counts) > 1:
        logger.warning(
            "the database holds %d scenarios; the report shows %s (%d runs)",
            len(counts),
            counts.index[0],
            counts.iloc[0],
        )
    return str(counts.index[0])


@dataclass(frozen=True)
class ScoreSource:
    """Where the report's scores come from.

    Attributes:
        stored: True when read from the ``scores`` table (``cbfsweep score``); False when
            computed in memory with the default score because nothing is stored yet.
        effort: Effort column of the score.
        normalise: Scope of the minima, ``scenario`` or ``global``.
        scored_at: When ``cbfsweep score`` ran (UTC, ISO 8601); empty when not stored.
        unscored: Runs added after the last ``cbfsweep score`` (no stored score; shown as 0).
    """

    stored: bool
    effort: str = "ctrl_effort"
    normalise: str = "scenario"
    scored_at: str = ""
    unscored: int = 0

    @property
    def note(self) -> str:
        """One sentence for the report saying which scores it shows."""
        if not self.stored:
            return (
                "Scores: not stored; run `cbfsweep score`. The figures and the best-gains table "
                f"use the default score computed in memory ({self.effort}, minima per scenario "
                "and r_o), and there is no training table yet."
            )
        text = (
            f"Scores: as stored by `cbfsweep score` at {self.scored_at} "
            f"(effort {self.effort}, minima per "
            f"{'scenario and r_o' if self.normalise == 'scenario' else 'database'})."
        )
        if self.unscored:
            text += (
                f" {self.unscored} runs were added after it and have no stored score (shown as "
                "0); run `cbfsweep score` again."
            )
        return text


def score_source(store: Store) -> ScoreSource:
    """Which scores :func:`scored_runs` gives: the stored ones, or the default in memory."""
    settings = store.query("score_settings", {})
    if settings.empty:
        return ScoreSource(stored=False)
    if len(settings) > 1:
        logger.warning(
            "the scores table mixes %d score settings; showing them as stored", len(settings)
        )
    first = settings.iloc[0]
    counts = store.query("score_count", {}).iloc[0]
    return ScoreSource(
        stored=True,
        effort=str(first["effort"]),
        normalise=str(first["normalise"]),
        scored_at=str(first["scored_at"]),
        unscored=int(counts["stale"]),
    )


def choose_scenario(
    store: Store, scenario_hash: str | None = None, scenario_file: Path | str | None = None
) -> str:
    """The scenario a report draws: ``scenario_hash``, the hash of ``scenario_file``, or else
    the scenario with the most runs (a warning names it when the database holds several).

    Raises:
        ConfigError: Both options given, a malformed file, or a scenario without runs in the
            database (the message lists the available hashes).
        StoreError: The database has no runs.
    """
    if scenario_hash is not None and scenario_file is not None:
        raise ConfigError("give --scenario-hash or --scenario FILE, not both")
    if scenario_hash is not None or scenario_file is not None:
        return resolve_scenario_hash(store, scenario_hash, scenario_file)
    found = store.query("scenario_hashes", {})
    if found.empty:
        raise StoreError(f"{store.path}: the database has no runs; run `cbfsweep run` first")
    if len(found) > 1:
        logger.warning(
            "the database holds %d scenarios; the report shows %s (%d runs, the most); choose "
            "another with --scenario-hash or --scenario (cbfsweep scenarios --db lists them)",
            len(found),
            found["scenario_hash"].iloc[0],
            found["runs"].iloc[0],
        )
    return str(found["scenario_hash"].iloc[0])


def scenario_note(store: Store, key: str) -> str:
    """One sentence naming the scenario drawn: its hash, runs and how it differs from the
    default :class:`Scenario`."""
    found = store.query("scenario_hashes", {})
    runs = int(found.loc[found["scenario_hash"] == key, "runs"].sum())
    others = len(found) - 1
    changes = scenario_differences(store.scenario(key), Scenario())
    differs = (
        "differs from the default scenario in "
        + ", ".join(f"{name} = {json.dumps(mine)}" for name, (mine, _) in changes.items())
        if changes
        else "the default scenario"
    )
    text = f"Scenario: {key} ({runs} runs; {differs})."
    if others:
        text += f" The database holds {others} more; `cbfsweep scenarios --db` lists them."
    return text


def scored_runs(store: Store, scenario_hash: str | None = None) -> pd.DataFrame:
    """The runs of one scenario (the largest one by default) with a ``score`` column.

    The score is the stored one (``cbfsweep score``; 0 for runs that are not good or have no
    stored score) when the ``scores`` table holds any, else the default score computed in
    memory (see :func:`score_source`).
    """
    runs = store.runs_frame()
    if runs.empty:
        raise StoreError(f"{store.path}: the database has no runs; run `cbfsweep run` first")
    key = scenario_hash or _pick_scenario(runs)
    runs = runs[runs["scenario_hash"] == key].copy()
    if runs.empty:
        raise StoreError(f"{store.path}: no runs of scenario {key!r}")
    if score_source(store).stored:
        stored = ranked_runs(store).set_index("run_id")["score"]
        runs["score"] = runs["run_id"].map(stored).fillna(0.0).astype(float)
    else:
        runs["score"] = score_frame(runs)
    return runs.reset_index(drop=True)


def training_table(store: Store, scenario_hash: str, k: int) -> tuple[pd.DataFrame, str]:
    """The paper's Table 1 as ``cbfsweep dataset --top-k k`` writes it, and its caption.

    Read with :func:`cbfsweep.dataset.top_k` from the stored scores; empty, with a caption
    saying why, when nothing is scored or no run of the scenario is good.
    """
    source = score_source(store)
    if not source.stored:
        return pd.DataFrame(), (
            "The paper's Table 1, the input of `cbfsweep train`: not stored; run "
            "`cbfsweep score`, then this is the table `cbfsweep dataset` writes."
        )
    caption = (
        f"The paper's Table 1, the input of `cbfsweep train`: the table `cbfsweep dataset "
        f"--top-k {k}` writes, ranked by the stored score ({source.effort})."
    )
    try:
        return stored_top_k(store, k, scenario_hash), caption
    except StoreError as exc:
        return pd.DataFrame(), f"{caption} {exc}."


def _curve(
    store: Store,
    row: pd.Series,
    label: str,
    colour: str | None,
    obstacle: SphereObstacle | None = None,
) -> PathCurve:
    traj = store.trajectory(str(row["run_id"]))
    columns = {name: traj[name].to_numpy() for name in traj.columns}
    return PathCurve(label, columns, colour, obstacle)


def _gain_label(row: pd.Series) -> str:
    return f"κ1={row['k1']:g}, κ2={row['k2']:g}"


def figure_fixed_gains(store: Store, runs: pd.DataFrame, sim: Simulator, path: Path) -> str:
    """Figure 1: one gain pair, a small and a large obstacle; returns the caption detail."""
    radii = sorted(runs["r_o"].unique())
    small, large = radii[0], radii[-1]
    a = runs[runs["r_o"] == small].set_index(["k1", "k2"])
    b = runs[runs["r_o"] == large].set_index(["k1", "k2"])
    common = a.index.intersection(b.index)
    if len(common) == 0:
        raise StoreError("figure 1 needs one gain pair simulated at two radii")
    statuses = {g: {str(a.loc[g, "status"]), str(b.loc[g, "status"])} for g in common}
    contrast = [g for g in common if statuses[g] == {"good", "collided"}]
    candidates = contrast or [g for g in common if len(statuses[g]) > 1] or list(common)

    def good_score(g: tuple[float, float]) -> float:
        return float(max(a.loc[g, "score"], b.loc[g, "score"]))

    gains = max(candidates, key=lambda g: (good_score(g), -g[0], -g[1]))
    rows = [a.loc[gains].copy(), b.loc[gains].copy()]
    curves = []
    for row, r_o, colour in zip(rows, (small, large), ("tab:blue", "tab:red"), strict=True):
        row["k1"], row["k2"] = gains
        curves.append(
            _curve(store, row, f"r_o={r_o:g} m: {row['status']}", colour, sim.obstacle(r_o))
        )
    fig = draw_paths(
        curves,
        [sim.obstacle(small), sim.obstacle(large)],
        title=f"Fixed gains κ1={gains[0]:g}, κ2={gains[1]:g}: small vs large obstacle",
    )
    save(fig, path)
    caption = (
        f"The same gains (κ1 = {gains[0]:g}, κ2 = {gains[1]:g}) with the smallest "
        f"(r_o = {small:g} m, {rows[0]['status']}) and the largest obstacle "
        f"(r_o = {large:g} m, {rows[1]['status']}); both obstacles are drawn. "
        "Gains that are right for one obstacle size are not for another, which is why the gains "
        "should depend on r_o."
    )
    if rows[0]["status"] == "collided" and rows[1]["status"] == "good":
        caption += (
            " In this scenario it is the small obstacle that is hit, presumably because its "
            "barrier becomes active "
            "later, when the arm already moves fast towards it, and the same gains that go "
            "around the large obstacle cannot brake in time (the paper's Figure 1 shows the "
            "opposite case)."
        )
    elif not contrast:
        caption += " No gain pair of this grid avoids one of the two obstacles and hits the other."
    return caption


def figure_2_radius(runs: pd.DataFrame, r_o: float = 0.2) -> float:
    """The radius Figure 2 draws: the swept radius nearest ``r_o`` [m] (the paper's 0.2 m)."""
    radii = np.array(sorted(runs["r_o"].unique()))
    return float(radii[np.argmin(np.abs(radii - r_o))])


def figure_four_gains(
    store: Store, runs: pd.DataFrame, sim: Simulator, path: Path, r_o: float = 0.2
) -> str:
    """Figure 2: one radius, the best run, two more conservative good runs, one collision.

    The radius is :func:`figure_2_radius` of ``r_o``.
    """
    r_sel = figure_2_radius(runs, r_o)
    part = runs[runs["r_o"] == r_sel]
    good = part[part["status"] == "good"].sort_values(
        ["score", "k1", "k2"], ascending=[False, True, True]
    )
    if good.empty:
        raise StoreError(f"figure 2 needs a good run at r_o = {r_sel:g} m")
    best = good.iloc[0]
    wider = good[good["min_clearance"] > best["min_clearance"]].sort_values("min_clearance")
    chosen: list[tuple[pd.Series, str, str]] = [(best, f"best: {_gain_label(best)}", "tab:green")]
    if len(wider) >= 2:
        for q, colour in ((0.5, "tab:blue"), (1.0, "tab:purple")):
            row = wider.iloc[min(int(q * (len(wider) - 1)), len(wider) - 1)]
            chosen.append((row, f"conservative: {_gain_label(row)}", colour))
    collided = part[part["status"] == "collided"].sort_values(["min_clearance", "k1", "k2"])
    if not collided.empty:
        row = collided.iloc[len(collided) // 2]
        chosen.append((row, f"collides: {_gain_label(row)}", "tab:red"))
    curves = [_curve(store, row, label, colour) for row, label, colour in chosen]
    fig = draw_paths(curves, [sim.obstacle(r_sel)], title=f"r_o = {r_sel:g} m, four gain pairs")
    save(fig, path)
    parts = ", ".join(
        f"{label} (score {row['score']:.3f}, min clearance {row['min_clearance']:.3f} m)"
        for row, label, _ in chosen
    )
    return (
        f"r_o = {r_sel:g} m: {parts}. The best run hugs the barrier sphere (dotted) and returns "
        "to the "
        "path early; the conservative ones stay farther away and return later (more tracking "
        "separation); the collided run enters the dashed circle (r_o + r_ee)."
    )


PREDICTED_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown")

PredictedRun = tuple[GainPrediction, RunResult]


def predicted_runs(model: GainModel, sim: Simulator, radii: Sequence[float]) -> list[PredictedRun]:
    """The model's gains at each radius [m], simulated in ``sim``'s scenario (Figure 3's runs)."""
    out = []
    for r_o in radii:
        prediction = model.predict(r_o)
        out.append((prediction, sim.run(RunSpec(r_o, prediction.k1, prediction.k2))))
    return out


def figure_predicted(
    model: GainModel,
    sim: Simulator,
    path: Path,
    radii: tuple[float, ...],
    runs: Sequence[PredictedRun] | None = None,
) -> tuple[str, pd.DataFrame]:
    """Figure 3: obstacle sizes simulated with the gains the trained model predicts.

    ``runs`` are :func:`predicted_runs` of ``model`` at ``radii`` (simulated here if None).
    """
    runs = list(runs) if runs is not None else predicted_runs(model, sim, radii)
    curves, obstacles, rows = [], [], []
    for i, (prediction, result) in enumerate(runs):
        r_o = prediction.r_o
        m = result.metrics
        colour = PREDICTED_COLOURS[i] if i < len(PREDICTED_COLOURS) else None
        curves.append(
            PathCurve(
                f"r_o={r_o:g} m: κ1={prediction.k1:.3g}, κ2={prediction.k2:.3g} ({m.outcome})",
                result.trajectory_columns(),
                colour,
                sim.obstacle(r_o),
            )
        )
        obstacles.append(sim.obstacle(r_o))
        rows.append(
            {
                "r_o": r_o,
                "k1": prediction.k1,
                "k2": prediction.k2,
                "outcome": m.outcome,
                "min_clearance": m.min_clearance,
                "ctrl_effort": m.ctrl_effort,
                "track_sep": m.track_sep,
            }
        )
    fig = draw_paths(curves, obstacles, title=f"Gains predicted by the {model.kind} model")
    save(fig, path)
    return (
        f"The {model.kind} model's gains for r_o = {', '.join(f'{r:g}' for r in radii)} m, "
        "simulated "
        "(the network inside the control loop, as in the paper's Figure 3). Look for both paths "
        "going around their obstacle and back onto the desired path before the end.",
        pd.DataFrame(rows),
    )


def model_comparison(
    models: Sequence[tuple[Path, GainModel, Sequence[PredictedRun]]], effort: str = "ctrl_effort"
) -> pd.DataFrame:
    """Per model and radius: the predicted gains and how the simulated run went.

    ``score`` is the paper's score normalised among the compared models' runs at the same r_o
    (``effort``; 1 = least effort and closest tracking of them, 0 = not a good run): the model
    files do not store their leave-one-radius-out CV, so the models are compared in the loop.
    """
    rows = []
    for path, model, runs in models:
        for prediction, result in runs:
            m = result.metrics
            rows.append(
                {
                    "model": model.kind,
                    "file": path.name,
                    "r_o": prediction.r_o,
                    "k1": prediction.k1,
                    "k2": prediction.k2,
                    "clipped": ", ".join(prediction.clipped),
                    "extrapolated": prediction.extrapolated,
                    "outcome": m.outcome,
                    "good_run": m.good_run,
                    "min_clearance": m.min_clearance,
                    effort: getattr(m, effort),
                    "track_sep": m.track_sep,
                }
            )
    table = pd.DataFrame(rows)
    if table.empty:
        return table
    table["score"] = score_frame(table.assign(scenario_hash=""), effort=effort)  # per r_o
    return table


def figure_model_gains(
    models: Sequence[tuple[Path, GainModel, Sequence[PredictedRun]]],
    training: pd.DataFrame,
    path: Path,
) -> None:
    """κ1(r_o) and κ2(r_o) of each model (clipped to its gain range), its simulated
    predictions (filled: good run, ×: not) and Table 1's best gains (black dots)."""
    radii = [p.r_o for _, _, runs in models for p, _ in runs]
    for _, model, _ in models:
        radii += list(model.metadata.r_o_values)
    grid = np.linspace(min(radii), max(radii), 121)
    curves = []
    for i, (file, model, runs) in enumerate(models):
        mean, _, _ = model.predict_raw(grid)
        lo, hi = model.metadata.gain_range
        points = [(p.r_o, p.k1, p.k2, r.metrics.good_run) for p, r in runs]
        colour = PREDICTED_COLOURS[i] if i < len(PREDICTED_COLOURS) else None
        label = f"{model.kind} ({file.name})" + (" — the paper's model" if i == 0 else "")
        curves.append(GainCurve(label, grid, np.clip(mean, lo, hi), points, colour))
    best = training[training["rank"] == 1] if not training.empty else training
    reference = best.loc[:, ["r_o", "k1", "k2"]].to_numpy(float) if not best.empty else None
    save(draw_gain_curves(curves, reference), path)


def figure_heatmaps(runs: pd.DataFrame, path: Path) -> None:
    """A κ1 × κ2 score map per r_o: collided and stalled cells marked, best cell outlined."""
    radii = sorted(runs["r_o"].unique())
    k1s = sorted(runs["k1"].unique())
    k2s = sorted(runs["k2"].unique())
    ncols = min(3, len(radii))
    nrows = math.ceil(len(radii) / ncols)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(4.4 * ncols, 3.9 * nrows), constrained_layout=True, squeeze=False
    )
    cmap = matplotlib.colormaps["viridis"]
    norm = matplotlib.colors.Normalize(vmin=0.0, vmax=1.0)
    for ax, r_o in zip(axes.flat, radii, strict=False):
        part = runs[runs["r_o"] == r_o]
        grid = np.full((len(k1s), len(k2s)), np.nan)
        status = np.full((len(k1s), len(k2s)), "", dtype=object)
        for row in part.itertuples():
            i, j = k1s.index(row.k1), k2s.index(row.k2)
            grid[i, j] = row.score
            status[i, j] = row.status
        rgba = cmap(norm(np.nan_to_num(grid, nan=0.0)))
        for (i, j), s in np.ndenumerate(status):
            if s in STATUS_FILL:
                rgba[i, j] = matplotlib.colors.to_rgba(STATUS_FILL[s])
            marker = STATUS_MARK.get(s)
            if marker:
                ax.text(j, i, marker, ha="center", va="center", color="k", fontsize=8)
        ax.imshow(rgba, origin="lower", aspect="auto")
        if np.nanmax(np.nan_to_num(grid, nan=0.0)) > 0:
            bi, bj = np.unravel_index(np.nanargmax(np.nan_to_num(grid, nan=-1.0)), grid.shape)
            ax.add_patch(plt.Rectangle((bj - 0.5, bi - 0.5), 1, 1, fill=False, ec="white", lw=2.2))
        ax.set_xticks(range(len(k2s)), [f"{k:g}" for k in k2s], fontsize=7, rotation=90)
        ax.set_yticks(range(len(k1s)), [f"{k:g}" for k in k1s], fontsize=7)
        ax.set_xlabel("κ2")
        ax.set_ylabel("κ1")
        ax.set_title(f"r_o = {r_o:g} m")
    for ax in list(axes.flat)[len(radii) :]:
        ax.axis("off")
    fig.colorbar(
        matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap),
        ax=axes,
        shrink=0.6,
        label="score of good runs",
    )
    fig.suptitle(
        "Score over the gain grid (red × collided, orange s stalled, grey ! failed; "
        "white box = best)"
    )
    save(fig, path)


def best_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per r_o: the best good run's gains and metrics, and the counts of each outcome."""
    rows = []
    for r_o, part in runs.groupby("r_o"):
        counts = part["status"].value_counts()
        good = part[part["status"] == "good"].sort_values(
            ["score", "k1", "k2"], ascending=[False, True, True]
        )
        best = good.iloc[0] if not good.empty else None
        rows.append(
            {
                "r_o": r_o,
                "k1": best["k1"] if best is not None else np.nan,
                "k2": best["k2"] if best is not None else np.nan,
                "score": best["score"] if best is not None else 0.0,
                "min_clearance": best["min_clearance"] if best is not None else np.nan,
                "ctrl_effort": best["ctrl_effort"] if best is not None else np.nan,
                "track_sep": best["track_sep"] if best is not None else np.nan,
                "runs": len(part),
                "good": int(counts.get("good", 0)),
                "collided": int(counts.get("collided", 0)),
                "stalled": int(counts.get("stalled", 0)),
                "failed": int(counts.get("failed", 0) + counts.get("diverged", 0)),
            }
        )
    return pd.DataFrame(rows)


def provenance_table(store: Store) -> pd.DataFrame:
    """The sweeps of the database with versions, machine, wall time and runs per second."""
    rows = store.connection.execute(
        "SELECT id, grid_name, solver, backend, jobs, n_runs, packages_json, git_revision, "
        "machine, "
        "started_at, finished_at FROM sweeps ORDER BY id"
    ).fetchall()
    out = []
    for (
        sweep_id,
        grid,
        solver,
        backend,
        jobs,
        n_runs,
        packages,
        git,
        machine,
        started,
        finished,
    ) in rows:
        wall = math.nan
        if started and finished:
            wall = (pd.Timestamp(finished) - pd.Timestamp(started)).total_seconds()
        simulated = store.connection.execute(
            "SELECT count(*) FROM runs WHERE sweep_id = ?", (sweep_id,)
        ).fetchone()[0]
        versions = json.loads(packages) if packages else {}
        out.append(
            {
                "sweep": sweep_id,
                "grid": grid,
                "solver": solver,
                "backend": backend,
                "jobs": jobs,
                "runs": n_runs,
                "simulated": simulated,
                "wall_s": wall,
                "runs_per_s": simulated / wall if wall and wall > 0 and simulated else math.nan,
                "git": git or "",
                "machine": machine if isinstance(machine, str) else str(machine),
                "versions": ", ".join(f"{k} {v}" for k, v in sorted(versions.items())),
                "started": started,
                "finished": finished or "(unfinished)",
            }
        )
    return pd.DataFrame(out)


#: Columns of the per-search rows of ``cbfsweep compare-search`` the report summarises.
SEARCH_COLUMNS = ("r_o", "strategy", "simulations", "regret")
#: Columns every validation table has (``cbfsweep validate --json``: one object per radius).
VALIDATION_KEYS = ("r_o", "k1", "k2")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _read_csv(path: Path, what: str) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except Exception as exc:  # pandas raises many types (decode, parser, empty) for a bad file
        raise ConfigError(f"{path}: not a readable {what} CSV ({type(exc).__name__})") from None


def _numeric(table: pd.DataFrame, columns: Sequence[str], path: Path, what: str) -> None:
    for column in columns:
        values = pd.to_numeric(table[column], errors="coerce")
        if values.isna().any() or not np.isfinite(values.to_numpy(float)).all():
            raise ConfigError(f"{path}: column {column} of the {what} must hold finite numbers")
        table[column] = values.astype(float)


def read_search_table(path: Path) -> pd.DataFrame:
    """The ``search_compare.csv`` of ``cbfsweep compare-search`` (one row per r_o, strategy, seed).

    Raises:
        ConfigError: Missing, unreadable, without rows or without the columns
            :data:`SEARCH_COLUMNS`, or with non-numeric r_o or simulations.
    """
    what = "compare-search table"
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    table = _read_csv(path, what)
    missing = [c for c in SEARCH_COLUMNS if c not in table.columns]
    if missing or table.empty:
        raise ConfigError(
            f"{path}: not the search_compare.csv of cbfsweep compare-search: "
            + (f"no column(s) {', '.join(missing)}" if missing else "no rows")
            + f" (expected at least {', '.join(SEARCH_COLUMNS)})"
        )
    _numeric(table, ("r_o", "simulations"), path, what)
    table["regret"] = pd.to_numeric(table["regret"], errors="coerce")  # NaN: no good grid run
    return table


def read_validation_table(path: Path) -> pd.DataFrame:
    """The JSON of ``cbfsweep validate --json`` (or a CSV of its rows), one row per radius.

    Raises:
        ConfigError: Missing or unreadable, malformed JSON, no rows, or rows without
            :data:`VALIDATION_KEYS` as finite numbers.
    """
    what = "validation table"
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{path}: not valid JSON ({exc})") from None
        rows = data.get("radii") if isinstance(data, dict) else data
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise ConfigError(
                f"{path}: not the JSON of cbfsweep validate --json (an object whose 'radii' is "
                "a list of objects)"
            )
        table = pd.json_normalize(rows)
    else:
        table = _read_csv(path, what)
    missing = [c for c in VALIDATION_KEYS if c not in table.columns]
    if missing or table.empty:
        raise ConfigError(
            f"{path}: not a validation table of cbfsweep validate: "
            + (f"no {', '.join(missing)}" if missing else "no rows")
            + f" (each radius needs {', '.join(VALIDATION_KEYS)})"
        )
    _numeric(table, VALIDATION_KEYS, path, what)
    return table


def check_png(path: Path) -> Path:
    """``path`` if it is a PNG file (by its signature), else a :class:`ConfigError`."""
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        with path.open("rb") as file:
            head = file.read(len(_PNG_SIGNATURE))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if head != _PNG_SIGNATURE:
        raise ConfigError(f"{path}: not a PNG image (the plot of cbfsweep compare-search)")
    return path


@dataclass(frozen=True)
class ReportInputs:
    """The optional inputs of a report, read and checked before anything is written.

    Attributes:
        models: The gain models (file, model); the first one is the paper's Figure 3.
        validation: Rows of ``cbfsweep validate --json``.
        search: Per-search rows of ``cbfsweep compare-search``.
        search_plot: Its PNG plot.
    """

    models: tuple[tuple[Path, GainModel], ...] = ()
    validation: pd.DataFrame | None = None
    search: pd.DataFrame | None = None
    search_plot: Path | None = None


def read_inputs(
    model: Path | Sequence[Path] | None = None,
    validation: Path | None = None,
    search: Path | None = None,
    search_plot: Path | None = None,
) -> ReportInputs:
    """Read and check every optional input of a report.

    Raises:
        ConfigError: A table or plot that is not what its command writes.
        ModelError: A model file that is not a cbfsweep gain model.
    """
    paths = [] if model is None else [model] if isinstance(model, (str, Path)) else list(model)
    models = tuple((Path(path), GainModel.load(path)) for path in paths)
    return ReportInputs(
        models=models,
        validation=None if validation is None else read_validation_table(validation),
        search=None if search is None else read_search_table(search),
        search_plot=None if search_plot is None else check_png(search_plot),
    )


VALIDATION_COLUMNS = (
    "r_o",
    "k1",
    "k2",
    "held_out",
    "outcome",
    "good_run",
    "metrics.min_clearance",
    "relative_score",
    "best_k1",
    "best_k2",
    "clipped",
    "extrapolated",
)


def validation_summary(table: pd.DataFrame | None) -> pd.DataFrame:
    """The columns of a ``cbfsweep validate --json`` table a reader needs."""
    if table is None or table.empty:
        return pd.DataFrame()
    cols = [c for c in VALIDATION_COLUMNS if c in table.columns]
    return table.loc[:, cols].rename(columns={"metrics.min_clearance": "min_clearance"})


def search_summary(table: pd.DataFrame | None) -> pd.DataFrame:
    """Per r_o and strategy: median simulations, mean and worst regret, median to 1 % / 5 %.

    Takes the per-search rows of ``cbfsweep compare-search`` (one row per r_o, strategy and
    seed; see :func:`read_search_table`).
    """
    if table is None or table.empty:
        return pd.DataFrame()
    aggregations: dict[str, tuple[str, str]] = {
        "searches": ("simulations", "size"),
        "simulations": ("simulations", "median"),
        "mean_regret": ("regret", "mean"),
        "worst_regret": ("regret", "max"),
    }
    for col in ("to_1pct", "to_5pct"):
        if col in table.columns:
            aggregations[f"median_{col}"] = (col, "median")
    return table.groupby(["r_o", "strategy"], sort=True).agg(**aggregations).reset_index()


#: The ``<title>`` of every report's ``index.html``: how a folder is known to hold a report.
REPORT_TITLE = "cbfsweep report"


def _check_out_dir(out_dir: Path | str) -> Path:
    """The absolute report folder, if it can be (re)placed by a new report.

    Raises:
        ConfigError: ``out_dir`` is a file, the working folder or one of its parents, a
            folder that holds files but no previous report, below a regular file, or in a
            place where no file can be created (read-only, ``/proc``).
    """
    out = Path(os.path.abspath(out_dir))
    if not out.name or out == Path.cwd() or out in Path.cwd().parents:
        raise ConfigError(
            f"{out_dir}: the report folder must not be the working folder or above it"
        )
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out_dir}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not _is_report(out):
        raise ConfigError(
            f"{out_dir}: holds files but no cbfsweep report (index.html), and a report replaces "
            "its whole folder; choose a new or empty folder"
        )
    ancestor = out.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(f"{out_dir}: {ancestor} is a file, not a folder")
    try:  # an anonymous file: no name ever appears in the folder
        with tempfile.TemporaryFile(dir=ancestor):
            pass
    except OSError as exc:
        raise ConfigError(f"{out_dir}: cannot write in {ancestor}: {exc.strerror or exc}") from None
    return out


def _is_report(folder: Path) -> bool:
    index = folder / "index.html"
    try:
        head = index.read_text(encoding="utf-8", errors="replace")[:500]
    except OSError:
        return False
    return f"<title>{REPORT_TITLE}</title>" in head


def _remove_stale_staging(out: Path) -> None:
    """Delete temporary folders left by a report process that no longer runs."""
    for pattern in (f".{out.name}.tmp-*", f".{out.name}.old-*"):
        for folder in out.parent.glob(pattern):
            pid = folder.name.rsplit("-", 1)[-1]
            if pid.isdigit() and not _process_alive(int(pid)):
                shutil.rmtree(folder, ignore_errors=True)


def _swap_into_place(staging: Path, out: Path) -> None:
    """Replace ``out`` (if any) by ``staging``: rename old away, rename new in, delete old."""
    if not out.exists():
        os.rename(staging, out)
        return
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    shutil.rmtree(old, ignore_errors=True)
    os.rename(out, old)
    try:
        os.rename(staging, out)
    except OSError:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def build_report(
    store: Store,
    out_dir: Path | str,
    model: Path | Sequence[Path] | None = None,
    validation: Path | None = None,
    search: Path | None = None,
    search_plot: Path | None = None,
    top_k: int = 5,
    predicted_radii: tuple[float, ...] = (0.12, 0.45),
    progress: Progress | None = None,
    scenario_hash: str | None = None,
    scenario_file: Path | None = None,
) -> Report:
    """Write the figures, ``index.html`` and ``report.md`` of ``store`` into ``out_dir``.

    The report draws one scenario of the database: see :func:`choose_scenario`. ``model`` is
    one model file or several: the first is the paper's Figure 3; with more than one, a
    section compares them (:func:`model_comparison`, :func:`figure_model_gains`).

    The report is built in a temporary sibling folder and replaces ``out_dir`` only when
    complete; on any failure ``out_dir`` is left as it was.

    Raises:
        ConfigError: ``out_dir`` cannot hold a report, or cannot be written; an input table
            or plot is not what its command writes (checked before anything is written).
        ModelError: ``model`` is not a cbfsweep gain model.
        StoreError: The database has no runs, or not the runs a figure needs.
    """
    inputs = read_inputs(model, validation, search, search_plot)
    key = choose_scenario(store, scenario_hash, scenario_file)
    drawn = store.scenario(key)
    for _, gain_model in inputs.models:
        gain_model.scenario_for(drawn, source=f"the report's scenario {key}")
    out = _check_out_dir(out_dir)
    for kept in (store.path, store.trajectory_dir):
        if out == Path(os.path.abspath(kept)) or out in Path(os.path.abspath(kept)).parents:
            raise ConfigError(
                f"{out_dir}: holds {kept}, and a report replaces its whole folder; write the "
                "report elsewhere"
            )
    staging = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_staging(out)
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir()
    except OSError as exc:
        raise ConfigError(f"{out_dir}: cannot write the report: {exc}") from None
    try:
        report = _write_report(
            store,
            staging,
            inputs,
            key,
            top_k=top_k,
            predicted_radii=predicted_radii,
            progress=progress,
        )
        _swap_into_place(staging, out)
    except OSError as exc:
        raise ConfigError(f"{out_dir}: cannot write the report: {exc}") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    report.out_dir = out
    return report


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

    say("figure 1: fixed gains, two obstacle sizes")
    caption = figure_fixed_gains(store, runs, sim, out / "fig1_fixed_gains.png")
    report.figures.append(
        Figure("fig1_fixed_gains.png", "Figure 1 — one gain pair, two obstacles", caption)
    )
    r_o = figure_2_radius(runs)
    say(f"figure 2: four gain pairs at r_o = {r_o:g} m")
    caption = figure_four_gains(store, runs, sim, out / "fig2_four_gains.png", r_o)
    report.figures.append(
        Figure("fig2_four_gains.png", f"Figure 2 — r_o = {r_o:g} m, four gain pairs", caption)
    )
    source = score_source(store)
    training, training_caption = training_table(store, key, top_k)
    if inputs.models:
        first_path, first = inputs.models[0]
        say(f"figure 3: gains predicted by the {first.kind} model")
        first_runs = predicted_runs(first, sim, predicted_radii)
        caption, predicted = figure_predicted(
            first, sim, out / "fig3_predicted.png", predicted_radii, first_runs
        )
        report.figures.append(
            Figure("fig3_predicted.png", "Figure 3 — predicted gains in the loop", caption)
        )
        report.tables.append(
            ("Runs with predicted gains", f"The {len(predicted)} runs of Figure 3.", predicted)
        )
        if len(inputs.models) > 1:
            compared = [(first_path, first, first_runs)]
            for path, gain_model in inputs.models[1:]:
                say(f"comparison: gains predicted by the {gain_model.kind} model")
                compared.append(
                    (path, gain_model, predicted_runs(gain_model, sim, predicted_radii))
                )
            figure_model_gains(compared, training, out / "fig4_models.png")
            kinds = ", ".join(f"{m.kind} ({p.name})" for p, m, _ in compared)
            report.figures.append(
                Figure(
                    "fig4_models.png",
                    "Gain models compared",
                    f"κ1 and κ2 against r_o as each model predicts them ({kinds}; the first, "
                    f"{first.kind}, is the paper's model of Figure 3), clipped to the grid's gain "
                    "range, with Table 1's best gains per r_o as black dots. Markers are the "
                    f"predictions at r_o = {', '.join(f'{r:g}' for r in predicted_radii)} m, "
                    "simulated as in Figure 3: filled when the run was good, × when not.",
                )
            )
            report.tables.append(
                (
                    "Gain models compared",
                    "Each model's gains at the radii of Figure 3, simulated in the report's "
                    "scenario. The model files do not store their leave-one-radius-out CV "
                    "(`cbfsweep train --json` prints it), so the models are compared in the "
                    f"loop: score is the paper's score ({source.effort}) normalised among the "
                    "compared models' runs at the same r_o (1 = the least effort and the "
                    "closest tracking of them; 0 = not a good run).",
                    model_comparison(compared, source.effort),
                )
            )
    say("score heatmaps")
    figure_heatmaps(runs, out / "heatmaps.png")
    report.figures.append(
        Figure(
            "heatmaps.png",
            "Score over κ1 × κ2, per obstacle radius",
            "Bright cells are good runs with low effort and tracking separation; × collided "
            "(mostly "
            "complex ECBF poles, small κ2 against κ1), s stalled (κ2 large against κ1: the filter "
            "brakes in front of the obstacle). The white box is the best cell of each radius; look "
            "for it moving as r_o grows.",
        )
    )
    report.tables.append(
        (
            "Best gains per obstacle radius",
            "Best good run per r_o by score (ties: smaller κ1, then κ2) and the outcome counts.",
            best_table(runs),
        )
    )
    report.tables.append((f"Training table (top {top_k} per r_o)", training_caption, training))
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
        shutil.copyfile(inputs.search_plot, out / "search_compare.png")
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
    report.tables.append(("Provenance", "Sweeps stored in the database.", provenance_table(store)))
    _write_markdown(report, store)
    _write_html(report, store)
    return report


def _fmt(value: object) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "—"
        return f"{value:.4g}"
    return str(value)


def _write_markdown(report: Report, store: Store) -> None:
    lines = ["# cbfsweep report", "", f"Database: `{store.path}`", ""]
    for note in report.notes:
        lines += [note, ""]
    for fig in report.figures:
        lines += [f"## {fig.title}", "", f"![{fig.title}]({fig.file})", "", fig.caption, ""]
    for title, caption, table in report.tables:
        lines += [f"## {title}", "", caption, ""]
        if table.empty:
            lines += ["(empty)", ""]
            continue
        cols = [str(c) for c in table.columns]
        lines.append("| " + " | ".join(cols) + " |")
        lines.append("|" + "---|" * len(cols))
        for row in table.itertuples(index=False):
            lines.append("| " + " | ".join(_fmt(v) for v in row) + " |")
        lines.append("")
    report.report_md.write_text("\n".join(lines), encoding="utf-8")


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto; padding: 0 1em; }
img { max-width: 100%; border: 1px solid #ddd; }
table { border-collapse: collapse; font-size: 0.85em; margin-bottom: 1em; }
th, td { border: 1px solid #ccc; padding: 2px 6px; text-align: right; }
th { background: #f3f3f3; }
figcaption, p.caption { color: #444; }
"""


def _write_html(report: Report, store: Store) -> None:
    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{REPORT_TITLE}</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>cbfsweep report</h1>",
        f"<p>Database: <code>{html.escape(str(store.path))}</code></p>",
        *(f"<p class='note'>{html.escape(note)}</p>" for note in report.notes),
    ]
    for fig in report.figures:
        parts.append(
            f"<figure><h2>{html.escape(fig.title)}</h2>"
            f"<img src='{html.escape(fig.file)}' alt='{html.escape(fig.title)}'>"
            f"<figcaption>{html.escape(fig.caption)}</figcaption></figure>"
        )
    for title, caption, table in report.tables:
        parts.append(f"<h2>{html.escape(title)}</h2><p class='caption'>{html.escape(caption)}</p>")
        parts.append(table.to_html(index=False, float_format=lambda v: f"{v:.4g}", na_rep="—"))
    parts.append("</body></html>")
    report.index_html.write_text("\n".join(parts), encoding="utf-8")
