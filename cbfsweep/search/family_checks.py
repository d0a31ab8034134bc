"""A family model checked where no single training command looks (docs/search.md).

Four checks, each resumable (every simulation is an ordinary run of a results database, found
again on a rerun):

- :func:`sweep_off_grid`: at each off-grid check point (:data:`OFF_GRID_POINTS`: inside the
  family's ranges, off its grid) the paper's 14 × 14 gains at the point's r_o, 196 grid runs;
- :func:`check_off_grid`: at each point the model's prediction, simulated, and the local
  search from it (:func:`cbfsweep.search.refine.refine_in_store`), each scored together with
  the point's 196 grid runs and divided by their best;
- :func:`loso_regret`: leave-one-scenario-out folds (``train --loso``) in a database without a
  grid, each held-out run scored together with every run the database holds at its point and
  radius;
- :func:`grid_partial` and :func:`grid_subset`: the same against a brute-force grid that may
  be unfinished, on the (point, r_o) it completed.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..core.config import RunSpec, load_scenario
from ..core.simulate import Simulator
from ..exceptions import ConfigError, StoreError
from ..pipeline.grids import PAPER_GAINS, load_grid
from ..pipeline.surrogate import GainModel
from ..pipeline.sweep import SweepSummary, run_sweep
from ..results.files import write_atomically
from ..results.score import judged_runs, normalised_scores
from ..results.store import Store
from . import Gains, SearchSpace
from .refine import refine_in_store

logger = logging.getLogger(__name__)

EFFORT = "ctrl_effort"
#: Two radii within this many metres are the same radius.
RADIUS_TOLERANCE = 1e-9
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
                run_sweep(store, load_grid(str(grid_file)), load_scenario(grid_file), jobs=jobs)
            )
    return summaries


def _at_radius(runs: pd.DataFrame, r_o: float) -> pd.DataFrame:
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
    runs = _at_radius(judged_runs(store, grid_only=True), point.r_o)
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


#: The columns of a leave-one-scenario-out fold that are not the point's features.
LOSO_COLUMNS = frozenset(
    {
        *("scenario_hash", "r_o", "k1", "k2", "outcome", "good_run", "min_clearance", "score"),
        *("grid_best", "best_k1", "best_k2", "regret", "score_gap", "grid_runs"),
    }
)


def _same_gains(runs: pd.DataFrame, k1: float, k2: float) -> npt.NDArray[np.bool_]:
    """Which of ``runs`` have the gains (κ1, κ2), to a relative 1e-9; shape (n,)."""
    same_k1 = np.isclose(runs["k1"].to_numpy(float), k1, rtol=1e-9)
    mask: npt.NDArray[np.bool_] = same_k1 & np.isclose(runs["k2"].to_numpy(float), k2, rtol=1e-9)
    return mask


def _fold_regret(store: Store, fold: Mapping[str, Any]) -> dict[str, Any]:
    """One fold scored together with every run the database holds at its point and radius."""
    key, r_o = str(fold["scenario_hash"]), float(fold["r_o"])
    pool = _at_radius(judged_runs(store, scenario_hash=key), r_o)
    mine = _same_gains(pool, float(fold["k1"]), float(fold["k2"]))
    if not mine.any():
        raise StoreError(f"{key}, r_o {r_o:g}: the held-out run is not in {store.path}")
    scores = normalised_scores(
        pool[EFFORT].to_numpy(float),
        pool["track_sep"].to_numpy(float),
        pool["good_run"].to_numpy(bool),
    )
    best = float(scores.max())
    score = float(scores[int(np.argmax(mine))])
    return {
        "scenario_hash": key,
        **{k: v for k, v in fold.items() if k not in LOSO_COLUMNS},
        "r_o": r_o,
        "k1": float(fold["k1"]),
        "k2": float(fold["k2"]),
        "good_run": bool(fold["good_run"]),
        "known_runs": len(pool),
        "regret": 1.0 - score / best if best > 0 else math.nan,
    }


def loso_regret(folds: Sequence[Mapping[str, Any]], db: Path) -> dict[str, Any]:
    """Leave-one-scenario-out ``folds`` (``train --loso``'s ``loso_folds``) in ``db``, each
    held-out run scored together with every run the database holds at its point and radius.

    Returns:
        ``reference``, ``folds`` (each: ``scenario_hash``, its features, ``r_o, k1, k2``,
        ``good_run``, ``known_runs``, ``regret`` = 1 − score / best), ``runs``, ``good``,
        ``regret_mean``, ``regret_max``.

    Raises:
        StoreError: A held-out run the database lacks.
    """
    with Store.open(db, read_only=True) as store:
        rows = [_fold_regret(store, fold) for fold in folds]
    regrets = [r["regret"] for r in rows if not math.isnan(r["regret"])]
    return {
        "reference": "every run the database holds at the point and radius",
        "folds": rows,
        "runs": len(rows),
        "good": sum(r["good_run"] for r in rows),
        "regret_mean": float(np.mean(regrets)) if regrets else math.nan,
        "regret_max": float(np.max(regrets)) if regrets else math.nan,
    }


#: The keys of a search's answer (``build-dataset``'s ``per_search``) besides its features.
ANSWER_KEYS = frozenset(
    {
        *("r_o", "scenario_hash", "k1", "k2", "run_id", "score", "outcome", "found_good"),
        *("simulations", "new_runs", "stop_reason", "warm_from", "warm_k1", "warm_k2"),
    }
)


def _partial_row(
    search: Mapping[str, Any], fold: Mapping[str, Any], here: pd.DataFrame, at: pd.DataFrame
) -> dict[str, Any]:
    """One (point, r_o) of :func:`grid_partial`: the search's answer and the held-out run."""
    answer = here[here["run_id"] == search["run_id"]].iloc[0]
    predicted = here[_same_gains(here, float(fold["k1"]), float(fold["k2"]))].iloc[0]
    first = scored_with_grid(at, answer.to_dict())
    second = scored_with_grid(at, predicted.to_dict())
    return {
        **{k: v for k, v in search.items() if k not in ANSWER_KEYS},
        "r_o": float(search["r_o"]),
        "search_k1": search["k1"],
        "search_k2": search["k2"],
        "search_ratio": first["ratio"],
        "loso_k1": float(fold["k1"]),
        "loso_k2": float(fold["k2"]),
        "loso_good_run": bool(fold["good_run"]),
        "loso_regret_vs_grid": 1.0 - second["ratio"],
        "grid_best_k1": first["best_k1"],
        "grid_best_k2": first["best_k2"],
    }


def grid_partial(
    searches: Sequence[Mapping[str, Any]],
    folds: Sequence[Mapping[str, Any]],
    db: Path,
    grid_db: Path,
) -> dict[str, Any]:
    """The search's answers (``build-dataset``'s ``per_search``) and the held-out runs of
    ``folds``, each scored together with the brute-force grid of its (point, r_o) in
    ``grid_db``, at every (point, r_o) whose 196 grid runs are all there.

    Returns:
        ``searches_with_grid``, ``searches``, ``rows`` and the mean and least search ratio, the
        mean and largest LOSO regret against the grid (None without a complete grid).
    """
    held = {(str(f["scenario_hash"]), round(float(f["r_o"]), 9)): f for f in folds}
    rows = []
    with Store.open(db, read_only=True) as store, Store.open(grid_db, read_only=True) as grid:
        known = judged_runs(store)
        grid_runs = judged_runs(grid, grid_only=True)
        for search in searches:
            key, r_o = str(search["scenario_hash"]), float(search["r_o"])
            at = _at_radius(grid_runs[grid_runs["scenario_hash"] == key], r_o)
            if len(at) != GRID_RUNS:
                continue
            here = _at_radius(known[known["scenario_hash"] == key], r_o)
            rows.append(_partial_row(search, held[(key, round(r_o, 9))], here, at))
    ratios = [r["search_ratio"] for r in rows]
    regrets = [r["loso_regret_vs_grid"] for r in rows]
    return {
        "searches_with_grid": len(rows),
        "searches": len(searches),
        "rows": rows,
        "search_ratio_mean": float(np.mean(ratios)) if rows else None,
        "search_ratio_min": float(np.min(ratios)) if rows else None,
        "loso_regret_mean": float(np.mean(regrets)) if rows else None,
        "loso_regret_max": float(np.max(regrets)) if rows else None,
    }


def complete_points(grid_db: Path, radii: int) -> set[str]:
    """Scenario hashes with all ``radii`` × 196 grid runs in ``grid_db``."""
    if radii < 1:
        raise ConfigError(f"radii must be ≥ 1, got {radii}", field="radii", value=radii)
    with Store.open(grid_db, read_only=True) as grid:
        runs = judged_runs(grid, grid_only=True)
    counts = runs.groupby("scenario_hash").size()
    return set(counts[counts == radii * GRID_RUNS].index)


def grid_subset(table: pd.DataFrame, grid_db: Path, radii: int) -> tuple[pd.DataFrame, int]:
    """``table``'s rows at the points whose brute-force grid is complete in ``grid_db``, and
    the count of those points."""
    keep = complete_points(grid_db, radii)
    return table[table["scenario_hash"].isin(keep)].reset_index(drop=True), len(keep)


__all__ = [
    "OFF_GRID_GOAL",
    "OFF_GRID_POINTS",
    "REFINED_GOAL",
    "OffGridPoint",
    "check_off_grid",
    "complete_points",
    "grid_partial",
    "grid_subset",
    "loso_regret",
    "scored_with_grid",
    "sweep_off_grid",
    "write_point_files",
]
