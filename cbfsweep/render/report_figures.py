"""The figures of a report: the paper's Figures 1-3, the gain models compared and the score
heatmaps, each written as a PNG with :func:`cbfsweep.render.figures.save`.

Each ``figure_*`` function chooses its runs from the scored runs of the scenario drawn
(:func:`cbfsweep.render.report_source.scored_runs`), draws them with :mod:`cbfsweep.render.figures`
and
returns its caption's detail where the choice depends on the data.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd

from ..core.barriers import SphereObstacle
from ..core.config import RunSpec, Scenario
from ..core.simulate import RunResult, Simulator
from ..exceptions import StoreError
from ..pipeline.surrogate import GainModel, GainPrediction
from ..results.score import best_first
from ..results.store import Store
from .figures import GainCurve, PathCurve, draw_gain_curves, draw_paths, plt, save

STATUS_FILL = {
    "collided": "#e8837f",
    "stalled": "#f4c36b",
    "failed": "#bbbbbb",
    "diverged": "#bbbbbb",
}
STATUS_MARK = {"collided": "×", "stalled": "s", "failed": "!", "diverged": "!"}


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


def _gains_at_both_ends(runs: pd.DataFrame) -> tuple[float, float, pd.Index]:
    """The smallest and largest radius [m] of ``runs`` and the (κ1, κ2) pairs run at both
    (none when the two are one radius)."""
    radii = sorted(runs["r_o"].unique())
    small, large = radii[0], radii[-1]
    a = runs[runs["r_o"] == small].set_index(["k1", "k2"]).index
    b = runs[runs["r_o"] == large].set_index(["k1", "k2"]).index
    return small, large, a.intersection(b) if small != large else a[:0]


def figure_1_absent(runs: pd.DataFrame) -> str:
    """Why Figure 1 cannot be drawn from ``runs``, as a sentence; empty when it can.

    Figure 1 shows one gain pair at two obstacle radii: it needs two radii and a gain pair
    simulated at both the smallest and the largest.
    """
    small, large, common = _gains_at_both_ends(runs)
    if small == large:
        return (
            "Figure 1 (one gain pair at two obstacle radii) is not drawn: the grid runs of "
            f"this scenario have one radius, r_o = {small:g} m."
        )
    if common.empty:
        return (
            "Figure 1 (one gain pair at two obstacle radii) is not drawn: no gain pair was "
            f"simulated at both the smallest (r_o = {small:g} m) and the largest radius "
            f"(r_o = {large:g} m)."
        )
    return ""


def figure_fixed_gains(store: Store, runs: pd.DataFrame, sim: Simulator, path: Path) -> str:
    """Figure 1: one gain pair, a small and a large obstacle; returns the caption detail.

    Raises:
        StoreError: :func:`figure_1_absent` of ``runs`` is not empty.
    """
    reason = figure_1_absent(runs)
    if reason:
        raise StoreError(reason)
    small, large, common = _gains_at_both_ends(runs)
    a = runs[runs["r_o"] == small].set_index(["k1", "k2"])
    b = runs[runs["r_o"] == large].set_index(["k1", "k2"])
    statuses = {g: {str(a.loc[g, "status"]), str(b.loc[g, "status"])} for g in common}
    contrast = [g for g in common if statuses[g] == {"good", "collided"}]
    differ = [g for g in common if len(statuses[g]) > 1]
    candidates = contrast or differ or list(common)

    score_a, score_b = a["score"].to_dict(), b["score"].to_dict()

    def good_score(g: tuple[float, float]) -> float:
        return float(max(score_a[g], score_b[g]))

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
        f"(r_o = {large:g} m, {rows[1]['status']}); both obstacles are drawn."
    )
    if differ:
        caption += (
            " Gains that are right for one obstacle size are not for another, which is why the "
            "gains should depend on r_o."
        )
    if rows[0]["status"] == "collided" and rows[1]["status"] == "good":
        caption += (
            " In this scenario it is the small obstacle that is hit (the paper's Figure 1 "
            "shows the opposite case)."
        )
    elif differ and not contrast:
        caption += " No gain pair of this grid avoids one of the two obstacles and hits the other."
    elif not differ:
        caption += (
            f" Each of the {len(common)} gain pairs simulated at both radii has the same "
            "outcome at both: this grid shows no gain pair that is right for one obstacle size "
            "and wrong for the other."
        )
    return caption


#: The number words of Figure 2's title (it draws one to four runs).
_COUNT_WORDS = {1: "one", 2: "two", 3: "three", 4: "four"}


def figure_2_radius(runs: pd.DataFrame, r_o: float = 0.2) -> float | None:
    """The radius Figure 2 draws: of the swept radii with a good run, the one nearest ``r_o``
    [m] (the paper's 0.2 m; the smaller of two as near); None when no run is good."""
    good = runs[runs["status"] == "good"]
    if good.empty:
        return None
    radii = np.array(sorted(good["r_o"].unique()))
    return float(radii[np.argmin(np.abs(radii - r_o))])


def figure_2_title(r_o: float, pairs: int) -> str:
    """Figure 2's heading: its radius [m] and how many gain pairs it draws."""
    return f"r_o = {r_o:g} m, {_COUNT_WORDS.get(pairs, str(pairs))} gain pair" + (
        "s" if pairs != 1 else ""
    )


def figure_four_gains(
    store: Store, runs: pd.DataFrame, sim: Simulator, path: Path, r_o: float = 0.2
) -> tuple[str, str]:
    """Figure 2: one radius, the best run, two more conservative good runs, one collision.

    The radius is :func:`figure_2_radius` of ``r_o``. Returns the title
    (:func:`figure_2_title`) and the caption detail; the conservative runs and the collided
    one are drawn when the radius has them.

    Raises:
        StoreError: No run of ``runs`` is good.
    """
    r_sel = figure_2_radius(runs, r_o)
    if r_sel is None:
        raise StoreError("figure 2 needs a good run")
    part = runs[runs["r_o"] == r_sel]
    good = part[part["status"] == "good"]
    good = good.iloc[best_first(good["score"], good["k1"], good["k2"], good["run_id"])]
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
    title = figure_2_title(r_sel, len(chosen))
    fig = draw_paths(curves, [sim.obstacle(r_sel)], title=title)
    save(fig, path)
    parts = ", ".join(
        f"{label} (score {row['score']:.3f}, min clearance {row['min_clearance']:.3f} m)"
        for row, label, _ in chosen
    )
    caption = (
        f"r_o = {r_sel:g} m: {parts}. The best run hugs the barrier sphere (dotted) and returns "
        "to the path early"
    )
    if len(wider) >= 2:
        caption += (
            "; the conservative ones stay farther away and return later (more tracking separation)"
        )
    if not collided.empty:
        caption += "; the collided run enters the dashed circle (r_o + r_ee)"
    caption += "."
    if len(wider) < 2:
        caption += (
            f" {'No good run' if wider.empty else 'One good run only'} at this radius stays "
            "farther from the obstacle than the best, so no conservative pair is drawn."
        )
    if collided.empty:
        caption += " No run at this radius collided."
    return title, caption


PREDICTED_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown")

PredictedRun = tuple[GainPrediction, RunResult]
_PATHS_WORDS = {1: "the path", 2: "both paths"}


def predicted_runs(model: GainModel, sim: Simulator, radii: Sequence[float]) -> list[PredictedRun]:
    """The model's gains at each radius [m], simulated in ``sim``'s scenario (Figure 3's runs)."""
    features = model.features_of(sim.scenario, "the report's scenario")  # a family model's
    out = []
    for r_o in radii:
        prediction = model.predict(r_o, features)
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
        "(the network inside the control loop, as in the paper's Figure 3). Look for "
        f"{_PATHS_WORDS.get(len(runs), 'every path')} going around "
        f"{'its' if len(runs) == 1 else 'their'} obstacle and back onto the desired path "
        "before the end.",
        pd.DataFrame(rows),
    )


def figure_model_gains(
    models: Sequence[tuple[Path, GainModel, Sequence[PredictedRun]]],
    training: pd.DataFrame,
    path: Path,
    scenario: Scenario | None = None,
) -> None:
    """κ1(r_o) and κ2(r_o) of each model (clipped to its gain range), its simulated
    predictions (filled: good run, ×: not) and Table 1's best gains (black dots). A family
    model's other features are those of ``scenario`` (the report's)."""
    radii = [p.r_o for _, _, runs in models for p, _ in runs]
    for _, model, _ in models:
        radii += list(model.metadata.r_o_values)
    grid = np.linspace(min(radii), max(radii), 121)
    curves = []
    for i, (file, model, runs) in enumerate(models):
        features = model.features_of(scenario, "the report's scenario")
        X = np.column_stack([grid, *(np.full(len(grid), features[f]) for f in features)])
        mean, _, _ = model.predict_raw(X if features else grid)
        lo, hi = model.metadata.gain_range
        points = [(p.r_o, p.k1, p.k2, r.metrics.good_run) for p, r in runs]
        colour = PREDICTED_COLOURS[i] if i < len(PREDICTED_COLOURS) else None
        label = f"{model.kind} ({file.name})" + (" — the paper's model" if i == 0 else "")
        curves.append(GainCurve(label, grid, np.clip(mean, lo, hi), points, colour))
    best = training[training["rank"] == 1] if not training.empty else training
    reference = best.loc[:, ["r_o", "k1", "k2"]].to_numpy(float) if not best.empty else None
    save(draw_gain_curves(curves, reference), path)


HEATMAP_TITLE = "Score over the gain grid"
HEATMAP_KEY = "(red × collided, orange s stalled, grey ! failed; white box = best)"


def figure_heatmaps(runs: pd.DataFrame, path: Path) -> str:
    """A κ1 × κ2 score map per r_o: collided and stalled cells marked, best cell outlined.

    The title is wrapped to the figure's width. Returns the caption.
    """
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
    one_line = f"{HEATMAP_TITLE} {HEATMAP_KEY}"
    title = fig.suptitle(one_line)
    width = title.get_window_extent().width  # pixels
    if width > 0.96 * fig.bbox.width:  # on two lines or more, each narrower than the figure
        per_line = max(20, int(len(one_line) * 0.9 * fig.bbox.width / width))
        title.set_text(f"{HEATMAP_TITLE}\n{textwrap.fill(HEATMAP_KEY, width=per_line)}")
    save(fig, path)
    caption = (
        "Bright cells are good runs with low effort and tracking separation; × collided (mostly "
        "complex ECBF poles, small κ2 against κ1), s stalled (κ2 large against κ1: the filter "
        "brakes in front of the obstacle)."
    )
    if len(radii) > 1:
        return caption + (
            " The white box is the best cell of each radius; look for it moving as r_o grows."
        )
    return caption + f" The white box is the best cell (one radius, r_o = {radii[0]:g} m)."
