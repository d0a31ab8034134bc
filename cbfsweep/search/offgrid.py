"""A family model at off-grid check points: predicted, simulated, refined, against a grid.

:func:`sweep_off_grid` sweeps, at each check point (:data:`OFF_GRID_POINTS`: inside the default
family's ranges, off its grid), the paper's 14 × 14 gains at the point's r_o (196 grid runs);
:func:`check_off_grid` predicts the point's gains, simulates them, refines them
(:func:`cbfsweep.search.refine.refine_in_store`) and scores each answer together with the
point's grid, as a fraction of its best (:func:`scored_with_grid`). Every simulation but the
plain prediction's is a run of the results database: a rerun simulates nothing else.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..core.config import RunSpec, load_scenario
from ..core.simulate import Simulator
from ..exceptions import ConfigError, StoreError
from ..pipeline.grids import PAPER_GAINS, load_grid
from ..pipeline.surrogate import GainModel
from ..pipeline.sweep import Execution, SweepSummary, run_sweep
from ..results.files import write_atomically
from ..results.score import RADIUS_TOLERANCE, judged_runs, normalised_scores
from ..results.store import Store
from . import Gains, SearchSpace
from .refine import refine_in_store

logger = logging.getLogger(__name__)

#: The effort column of the paper's score (the one the off-grid checks score with).
EFFORT = "ctrl_effort"
#: Runs a point's off-grid grid holds: the paper's gains squared.
GRID_RUNS = len(PAPER_GAINS) ** 2
#: Off-grid goals: the prediction's score ≥ this fraction of its grid's best (and a good run);
#: the refined answer's ≥ :data:`REFINED_GOAL`.
OFF_GRID_GOAL = 0.9
REFINED_GOAL = 0.97


@dataclass(frozen=True)
class OffGridPoint:
    """One off-grid check point of the default family.

    Attributes:
        obstacle_phase: Where on the path the obstacle sits, in (0, 1).
        t_move: Duration of the motion [s]; the run ends 2 s later (``t_end``).
        r_o: Obstacle radius [m].
    """

    obstacle_phase: float
    t_move: float
    r_o: float

    @property
    def t_end(self) -> float:
        """End of the run [s], t_move + 2 s as in docs/grids/family.toml."""
        return self.t_move + 2.0

    @property
    def name(self) -> str:
        """``phase<p>_tmove<t>_ro<r>``: the stem of the point's files."""
        return f"phase{self.obstacle_phase:g}_tmove{self.t_move:g}_ro{self.r_o:g}"

    def scenario_text(self) -> str:
        """The point's ``[scenario]`` table (TOML)."""
        return (
            f"[scenario]\nobstacle_phase = {self.obstacle_phase!r}\nt_move = {self.t_move!r}\n"
            f"t_end = {self.t_end!r}\n"
        )

    def grid_text(self) -> str:
        """The point's grid file: its r_o, the paper's gains, then its ``[scenario]``."""
        gains = ", ".join(f"{k:g}" for k in PAPER_GAINS)
        return (
            f'[grid]\nname = "offgrid-{self.name}"\nr_o = [{self.r_o!r}]\nk1 = [{gains}]\n'
            f"k2 = [{gains}]\n\n{self.scenario_text()}"
        )


#: The default family's off-grid check points (docs/search.md, "The default family").
OFF_GRID_POINTS: tuple[OffGridPoint, ...] = (
    OffGridPoint(0.42, 8.5, 0.27),
    OffGridPoint(0.6, 12.0, 0.1),
    OffGridPoint(0.35, 11.0, 0.4),
    OffGridPoint(0.55, 9.0, 0.2),
    OffGridPoint(0.65, 13.0, 0.35),
)


def write_point_files(directory: Path, point: OffGridPoint) -> tuple[Path, Path]:
    """Write the point's scenario file and its grid file into ``directory``; both paths.

    Raises:
        ConfigError: ``directory`` cannot be made or written in (names the field).
    """
    scenario = directory / f"{point.name}.toml"
    grid = directory / f"{point.name}_grid.toml"
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(
            f"{{directory}} {directory}: not a folder that can be made ({exc.strerror or exc})",
            field="directory",
            value=str(directory),
        ) from None
    write_atomically(scenario, _writer(point.scenario_text()))
    write_atomically(grid, _writer(point.grid_text()))
    return scenario, grid


def _writer(text: str) -> Callable[[Path], object]:
    """A ``write_atomically`` writer of ``text`` (UTF-8)."""
    return lambda path: path.write_text(text, encoding="utf-8")


def sweep_off_grid(
    db: Path, directory: Path, jobs: int, points: Sequence[OffGridPoint] = OFF_GRID_POINTS
) -> list[SweepSummary]:
    """Sweep each point's grid (196 runs; stored ones are reused) into ``db``."""
    grid_files = [write_point_files(directory, point)[1] for point in points]
    summaries = []
    with Store.create_or_open(db) as store:
        for point, grid_file in zip(points, grid_files, strict=True):
            logger.info("off-grid grid %s", point.name)
            summaries.append(
                run_sweep(
                    store,
                    load_grid(str(grid_file)),
                    load_scenario(grid_file),
                    execution=Execution(jobs=jobs),
                )
            )
    return summaries


def at_radius(runs: pd.DataFrame, r_o: float) -> pd.DataFrame:
    """The rows of ``runs`` at radius ``r_o`` [m] (within :data:`RADIUS_TOLERANCE`)."""
    return runs[np.isclose(runs["r_o"].to_numpy(float), r_o, rtol=0, atol=RADIUS_TOLERANCE)]


def scored_with_grid(grid: pd.DataFrame, run: Mapping[Any, Any]) -> dict[str, float]:
    """``run`` (``ctrl_effort``, ``track_sep``, ``good_run``) scored together with ``grid``'s
    runs (:func:`normalised_scores`): its score, the grid's best and its gains, and
    ``ratio`` = score / grid best (NaN without a good grid run)."""
    good = grid["good_run"].to_numpy(bool)
    scores = normalised_scores(
        np.append(grid[EFFORT].to_numpy(float), float(run[EFFORT])),
        np.append(grid["track_sep"].to_numpy(float), float(run["track_sep"])),
        np.append(good, bool(run["good_run"])),
    )
    best = int(np.argmax(scores[:-1]))
    grid_best = float(scores[best])
    return {
        "score": float(scores[-1]),
        "grid_best": grid_best,
        "best_k1": float(grid["k1"].iloc[best]),
        "best_k2": float(grid["k2"].iloc[best]),
        "ratio": float(scores[-1]) / grid_best if grid_best > 0 else math.nan,
    }


def _point_grid(store: Store, point: OffGridPoint) -> pd.DataFrame:
    """The point's 196 grid runs in ``store``.

    Raises:
        StoreError: Not all 196 are there (its grid was not swept).
    """
    keys = set(store.query("scenario_hashes", {})["scenario_hash"])
    hashes = set()
    for key in keys:
        scenario = store.scenario(key)
        if math.isclose(scenario.obstacle_phase, point.obstacle_phase) and math.isclose(
            scenario.t_move, point.t_move
        ):
            hashes.add(key)
    runs = at_radius(judged_runs(store, grid_only=True), point.r_o)
    runs = runs[runs["scenario_hash"].isin(hashes)]
    if len(runs) != GRID_RUNS:
        raise StoreError(
            f"{point.name}: {len(runs)} grid runs in {store.path}, expected {GRID_RUNS}: sweep "
            "the point's grid first (sweep_off_grid)"
        )
    return runs


def _check_point(
    model: GainModel, store: Store, directory: Path, point: OffGridPoint, refine: int
) -> dict[str, Any]:
    """One point of :func:`check_off_grid`: the prediction and its refinement, scored."""
    scenario_file, _ = write_point_files(directory, point)
    given = load_scenario(scenario_file)
    features = model.features_of(given)
    scenario = model.scenario_for(given, str(scenario_file))
    prediction = model.predict(point.r_o, features)
    plain = Simulator(scenario).run(RunSpec(prediction.r_o, prediction.k1, prediction.k2))
    lo, hi = model.metadata.gain_range
    refined = refine_in_store(
        store,
        scenario,
        "auto",
        prediction.r_o,
        Gains(prediction.k1, prediction.k2),
        refine,
        space=SearchSpace(float(lo), float(hi)),
    ).as_dict()
    grid = _point_grid(store, point)
    plain_run = {EFFORT: plain.metrics.ctrl_effort, "track_sep": plain.metrics.track_sep}
    first = scored_with_grid(grid, {**plain_run, "good_run": plain.metrics.good_run})
    second = scored_with_grid(grid, refined)
    logger.info(
        "%s: predicted (%.4g, %.4g) %s, %.3f of the grid best; refined (%.4g, %.4g) %.3f",
        point.name,
        prediction.k1,
        prediction.k2,
        plain.metrics.outcome,
        first["ratio"],
        refined["k1"],
        refined["k2"],
        second["ratio"],
    )
    return {
        "obstacle_phase": point.obstacle_phase,
        "t_move": point.t_move,
        "t_end": point.t_end,
        "r_o": point.r_o,
        "k1": prediction.k1,
        "k2": prediction.k2,
        "outcome": plain.metrics.outcome,
        "good_run": bool(plain.metrics.good_run),
        "ratio": first["ratio"],
        "refined_k1": refined["k1"],
        "refined_k2": refined["k2"],
        "refined_good_run": bool(refined["good_run"]),
        "refined_ratio": second["ratio"],
        "simulations": int(refined["simulations"]),
        "grid_best_k1": first["best_k1"],
        "grid_best_k2": first["best_k2"],
        "grid_good": int(grid["good_run"].sum()),
        "extrapolated": bool(prediction.extrapolated),
    }


def check_off_grid(
    model: GainModel,
    db: Path,
    directory: Path,
    refine: int,
    *,
    points: Sequence[OffGridPoint] = OFF_GRID_POINTS,
    label: str = "",
) -> dict[str, Any]:
    """At each point, the model's prediction simulated and refined (``refine`` simulations,
    stored in ``db``), each scored against the point's grid in ``db``.

    Returns:
        ``model`` (``label``, its file), ``refine``, ``points`` (one object per point: its
        fields, the predicted and refined gains, ``good_run``, ``ratio``, ``refined_ratio``,
        ``simulations``, the grid's best gains), ``all_good``, ``ratio_min``,
        ``refined_ratio_min`` and the goals: ``goal_predicted`` (every prediction good, ratio
        ≥ :data:`OFF_GRID_GOAL`), ``goal_refined`` (refined ratio ≥ :data:`REFINED_GOAL`).

    Raises:
        StoreError: A point whose grid is not in ``db`` (:func:`sweep_off_grid` first).
    """
    with Store.open(db) as store:
        rows = [_check_point(model, store, directory, point, refine) for point in points]
    ratios = [r["ratio"] for r in rows]
    refined_ratios = [r["refined_ratio"] for r in rows]
    all_good = all(r["good_run"] for r in rows)
    return {
        "model": label,
        "refine": refine,
        "points": rows,
        "all_good": all_good,
        "ratio_min": min(ratios),
        "refined_ratio_min": min(refined_ratios),
        "goal_predicted": all_good and min(ratios) >= OFF_GRID_GOAL,
        "goal_refined": min(refined_ratios) >= REFINED_GOAL,
    }


__all__ = [
    "GRID_RUNS",
    "OFF_GRID_GOAL",
    "OFF_GRID_POINTS",
    "REFINED_GOAL",
    "OffGridPoint",
    "at_radius",
    "check_off_grid",
    "scored_with_grid",
    "sweep_off_grid",
    "write_point_files",
]
