"""The default family's goal figures that no single cbfsweep command prints (docs/search.md).

Run by ``make family`` (and ``make family-grid``); each step is resumable (every simulation is
an ordinary run of a results database, found again on a rerun):

``offgrid-grids --db DB --dir DIR``
    At each off-grid check point (:data:`OFF_GRID_POINTS`: inside the family's ranges, off its
    grid), writes the point's scenario file and a grid file of its r_o with the paper's 14 × 14
    gains, and sweeps it into ``DB`` (``cbfsweep run``; 196 runs a point).
``offgrid --model MODEL --db DB --dir DIR --refine N --out JSON``
    At each point: ``cbfsweep predict --scenario --simulate --json`` (no refinement) and
    ``--refine N --db DB``; each run is scored together with the point's 196 grid runs (the
    paper's score, :func:`cbfsweep.results.score.normalised_scores`) and divided by the grid's
    best: the goals are ≥ 0.9 without refinement (and a good run), ≥ 0.97 with it.
``loso --dataset TABLE --db DB --model mlp|gp|interp --out JSON``
    Leave-one-scenario-out (``cbfsweep.pipeline.validate.leave_one_scenario_out``, what
    ``cbfsweep train --loso`` runs) in a database that holds no grid run: a search-built
    family (``train --db`` of it clips to the same range). The gain range is
    the paper grid's [1, 100], the family's search box; the held-out runs are stored in ``DB``
    (rerun: nothing simulated). Writes ``{"loso_folds": [...]}`` as ``train --json`` does.
``grid-partial --build-json B --train-json T --db DB --grid-db GRID --out JSON``
    At every (point, r_o) whose 196 brute-force runs are all in ``GRID`` (so also while
    ``make family-grid`` is unfinished): the search's answer and the held-out (LOSO) run of
    ``T``, each scored together with that grid, as a fraction of its best.
``grid-subset --grid-db GRID --table T --out T2``
    ``T``'s rows at the points whose brute-force grid is complete in ``GRID``: a partial
    ``make family-grid`` compared on the points it finished (``train --loso --db GRID``).
``loso-regret --train-json JSON --db DB --out JSON``
    Those folds (or ``train --loso --json``'s) in a database without a grid: each held-out run
    is scored together with every run the database holds at its (point, r_o) and compared
    with the best of them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from cbfsweep.results.score import judged_runs, normalised_scores
from cbfsweep.results.store import Store

#: Off-grid check points: (obstacle_phase, t_move [s], r_o [m]); t_end = t_move + 2 s as in
#: docs/grids/family.toml. The first is the issue's example.
OFF_GRID_POINTS: tuple[tuple[float, float, float], ...] = (
    (0.42, 8.5, 0.27),
    (0.6, 12.0, 0.1),
    (0.35, 11.0, 0.4),
    (0.55, 9.0, 0.2),
    (0.65, 13.0, 0.35),
)
PAPER_GAINS = (1, 3, 5, 10, 15, 20, 25, 30, 40, 50, 60, 70, 80, 100)
EFFORT = "ctrl_effort"
RADIUS_TOLERANCE = 1e-9


def cbfsweep(*args: str) -> str:
    """Run one cbfsweep command (the venv's, beside this Python) and return its stdout."""
    exe = Path(sys.executable).with_name("cbfsweep")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([str(exe), *args], env=env, stdout=subprocess.PIPE, text=True)
    if done.returncode != 0:
        raise SystemExit(f"cbfsweep {' '.join(args)}: exit {done.returncode}")
    return done.stdout


def point_name(phase: float, t_move: float, r_o: float) -> str:
    return f"phase{phase:g}_tmove{t_move:g}_ro{r_o:g}"


def write_point_files(directory: Path, phase: float, t_move: float, r_o: float) -> Path:
    """The point's scenario file (returned) and its grid file (beside it, ``*_grid.toml``)."""
    directory.mkdir(parents=True, exist_ok=True)
    name = point_name(phase, t_move, r_o)
    scenario = (
        f"[scenario]\nobstacle_phase = {phase!r}\nt_move = {t_move!r}\nt_end = {t_move + 2.0!r}\n"
    )
    gains = ", ".join(str(k) for k in PAPER_GAINS)
    grid = f'[grid]\nname = "offgrid-{name}"\nr_o = [{r_o!r}]\nk1 = [{gains}]\nk2 = [{gains}]\n\n'
    (directory / f"{name}.toml").write_text(scenario, encoding="utf-8")
    (directory / f"{name}_grid.toml").write_text(grid + scenario, encoding="utf-8")
    return directory / f"{name}.toml"


def offgrid_grids(db: Path, directory: Path, jobs: int) -> None:
    for phase, t_move, r_o in OFF_GRID_POINTS:
        scenario = write_point_files(directory, phase, t_move, r_o)
        grid = scenario.with_name(scenario.stem + "_grid.toml")
        print(f"== off-grid grid: phase {phase:g}, t_move {t_move:g} s, r_o {r_o:g} m", flush=True)
        cbfsweep("run", "--grid", str(grid), "--db", str(db), "--jobs", str(jobs))


def scored_with_grid(grid: pd.DataFrame, run: dict[str, Any]) -> dict[str, float]:
    """``run`` (predict's JSON) scored together with ``grid``'s runs: its score / grid best."""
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


def offgrid(model: Path, db: Path, directory: Path, refine: int) -> dict[str, Any]:
    rows = []
    for phase, t_move, r_o in OFF_GRID_POINTS:
        scenario = write_point_files(directory, phase, t_move, r_o)
        common = ("predict", "--model", str(model), "--r-o", repr(r_o), "--scenario", str(scenario))
        plain = json.loads(cbfsweep(*common, "--simulate", "--json"))
        refined = json.loads(cbfsweep(*common, "--refine", str(refine), "--db", str(db), "--json"))
        with Store.open(db, read_only=True) as store:
            runs = judged_runs(store, grid_only=True)
            runs = runs[np.isclose(runs["r_o"].to_numpy(float), r_o, rtol=0, atol=1e-9)]
            runs = runs[runs["scenario_hash"].isin(_hashes_of(store, phase, t_move))]
        if len(runs) != len(PAPER_GAINS) ** 2:
            raise SystemExit(
                f"{point_name(phase, t_move, r_o)}: {len(runs)} grid runs in {db}, expected "
                f"{len(PAPER_GAINS) ** 2}: run `offgrid-grids` first"
            )
        first = scored_with_grid(runs, plain)
        second = scored_with_grid(runs, refined)
        rows.append(
            {
                "obstacle_phase": phase,
                "t_move": t_move,
                "t_end": t_move + 2.0,
                "r_o": r_o,
                "k1": plain["k1"],
                "k2": plain["k2"],
                "good_run": bool(plain["good_run"]),
                "ratio": first["ratio"],
                "refined_k1": refined["k1"],
                "refined_k2": refined["k2"],
                "refined_good_run": bool(refined["good_run"]),
                "refined_ratio": second["ratio"],
                "simulations": int(refined["simulations"]),
                "grid_best_k1": first["best_k1"],
                "grid_best_k2": first["best_k2"],
                "grid_good": int(runs["good_run"].sum()),
                "extrapolated": bool(plain.get("extrapolated", False)),
            }
        )
        print(
            f"phase {phase:g}, t_move {t_move:g} s, r_o {r_o:g} m: predicted "
            f"({plain['k1']:.4g}, {plain['k2']:.4g}) {plain['outcome']}, "
            f"{first['ratio']:.3f} of the grid best ({first['best_k1']:g}, {first['best_k2']:g}); "
            f"--refine {refine}: ({refined['k1']:.4g}, {refined['k2']:.4g}) "
            f"{second['ratio']:.3f} in {refined['simulations']} simulations",
            flush=True,
        )
    ratios = [r["ratio"] for r in rows]
    refined_ratios = [r["refined_ratio"] for r in rows]
    return {
        "model": str(model),
        "refine": refine,
        "points": rows,
        "all_good": all(r["good_run"] for r in rows),
        "ratio_min": min(ratios),
        "refined_ratio_min": min(refined_ratios),
        "goal_predicted": all(r["good_run"] for r in rows) and min(ratios) >= 0.9,
        "goal_refined": min(refined_ratios) >= 0.97,
    }


def _hashes_of(store: Store, phase: float, t_move: float) -> set[str]:
    """The scenario hashes of the database whose phase and t_move are these."""
    keys = set(store.query("scenario_hashes", {})["scenario_hash"])
    found = set()
    for key in keys:
        scenario = store.scenario(key)
        if math.isclose(scenario.obstacle_phase, phase) and math.isclose(scenario.t_move, t_move):
            found.add(key)
    return found


def loso_regret(train_json: Path, db: Path) -> dict[str, Any]:
    folds = json.loads(train_json.read_text(encoding="utf-8"))["loso_folds"]
    rows = []
    with Store.open(db, read_only=True) as store:
        for fold in folds:
            key = str(fold["scenario_hash"])
            r_o = float(fold["r_o"])
            runs = judged_runs(store, scenario_hash=key)
            pool = runs[np.isclose(runs["r_o"].to_numpy(float), r_o, rtol=0, atol=1e-9)]
            mine = np.isclose(
                pool["k1"].to_numpy(float), float(fold["k1"]), rtol=1e-9
            ) & np.isclose(pool["k2"].to_numpy(float), float(fold["k2"]), rtol=1e-9)
            if not mine.any():
                raise SystemExit(f"{key}, r_o {r_o:g}: the held-out run is not in {db}")
            scores = normalised_scores(
                pool[EFFORT].to_numpy(float),
                pool["track_sep"].to_numpy(float),
                pool["good_run"].to_numpy(bool),
            )
            best = float(scores.max())
            score = float(scores[int(np.argmax(mine))])
            features = {k: v for k, v in fold.items() if k not in _LOSO_COLUMNS}
            rows.append(
                {
                    "scenario_hash": key,
                    **features,
                    "r_o": r_o,
                    "k1": float(fold["k1"]),
                    "k2": float(fold["k2"]),
                    "good_run": bool(fold["good_run"]),
                    "known_runs": len(pool),
                    "regret": 1.0 - score / best if best > 0 else math.nan,
                }
            )
    regrets = [r["regret"] for r in rows if not math.isnan(r["regret"])]
    return {
        "train_json": str(train_json),
        "reference": "every run the database holds at the point and radius",
        "folds": rows,
        "runs": len(rows),
        "good": sum(r["good_run"] for r in rows),
        "regret_mean": float(np.mean(regrets)) if regrets else math.nan,
        "regret_max": float(np.max(regrets)) if regrets else math.nan,
    }


#: The columns of a leave-one-scenario-out fold that are not the point's features.
_LOSO_COLUMNS = {
    "scenario_hash", "r_o", "k1", "k2", "outcome", "good_run", "min_clearance", "score",
    "grid_best", "best_k1", "best_k2", "regret", "score_gap", "grid_runs",
}  # fmt: skip


def loso(dataset: Path, db: Path, kind: str, top_ranks: int | None, jobs: int) -> dict[str, Any]:
    from cbfsweep.pipeline.dataset import read_dataset
    from cbfsweep.pipeline.validate import leave_one_scenario_out

    table = read_dataset(dataset)
    with Store.open(db) as store:
        folds = leave_one_scenario_out(table, store, kind, top_ranks=top_ranks, jobs=jobs)
    records = json.loads(folds.to_json(orient="records"))
    good = int(folds["good_run"].sum())
    print(f"leave-one-scenario-out ({kind}): {good}/{len(folds)} held-out runs good", flush=True)
    return {
        "dataset": str(dataset),
        "model": kind,
        "top_ranks": top_ranks,
        "loso": {"runs": len(folds), "good": good},
        "loso_folds": records,
    }


def grid_partial(build_json: Path, train_json: Path, db: Path, grid_db: Path) -> dict[str, Any]:
    """The search's answers and the held-out runs of ``train_json``, each scored together with
    the brute-force grid of its (point, r_o) in ``grid_db``, at every (point, r_o) whose 196
    grid runs are all there (a partial ``make family-grid`` too)."""
    build = json.loads(build_json.read_text(encoding="utf-8"))
    folds = json.loads(train_json.read_text(encoding="utf-8"))["loso_folds"]
    held = {(f["scenario_hash"], round(float(f["r_o"]), 9)): f for f in folds}
    rows = []
    with Store.open(db, read_only=True) as store, Store.open(grid_db, read_only=True) as grid:
        known = judged_runs(store)
        grid_runs = judged_runs(grid, grid_only=True)
        for search in build["per_search"]:
            key, r_o = str(search["scenario_hash"]), float(search["r_o"])
            at = grid_runs[
                (grid_runs["scenario_hash"] == key)
                & np.isclose(grid_runs["r_o"].to_numpy(float), r_o, rtol=0, atol=1e-9)
            ]
            if len(at) != len(PAPER_GAINS) ** 2:
                continue
            here = known[
                (known["scenario_hash"] == key)
                & np.isclose(known["r_o"].to_numpy(float), r_o, rtol=0, atol=1e-9)
            ]
            answer = here[here["run_id"] == search["run_id"]].iloc[0]
            fold = held[(key, round(r_o, 9))]
            mine = np.isclose(
                here["k1"].to_numpy(float), float(fold["k1"]), rtol=1e-9
            ) & np.isclose(here["k2"].to_numpy(float), float(fold["k2"]), rtol=1e-9)
            predicted = here[mine].iloc[0]
            first = scored_with_grid(at, answer.to_dict())
            second = scored_with_grid(at, predicted.to_dict())
            rows.append(
                {
                    "obstacle_phase": search["obstacle_phase"],
                    "t_move": search["t_move"],
                    "r_o": r_o,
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
            )
    regrets = [r["loso_regret_vs_grid"] for r in rows]
    return {
        "searches_with_grid": len(rows),
        "searches": len(build["per_search"]),
        "rows": rows,
        "search_ratio_mean": float(np.mean([r["search_ratio"] for r in rows])) if rows else None,
        "search_ratio_min": float(np.min([r["search_ratio"] for r in rows])) if rows else None,
        "loso_regret_mean": float(np.mean(regrets)) if rows else None,
        "loso_regret_max": float(np.max(regrets)) if rows else None,
    }


def complete_points(grid_db: Path, points_radii: int) -> set[str]:
    """Scenario hashes with all ``points_radii`` × 196 grid runs in ``grid_db``."""
    with Store.open(grid_db, read_only=True) as grid:
        runs = judged_runs(grid, grid_only=True)
    counts = runs.groupby("scenario_hash").size()
    return set(counts[counts == points_radii * len(PAPER_GAINS) ** 2].index)


def grid_subset(grid_db: Path, table: Path, radii: int, out: Path) -> int:
    """Write ``table``'s rows at the points whose brute-force grid is complete; their count."""
    from cbfsweep.pipeline.dataset import read_dataset, write_dataset

    keep = complete_points(grid_db, radii)
    frame = read_dataset(table)
    frame = frame[frame["scenario_hash"].isin(keep)].reset_index(drop=True)
    write_dataset(frame, out)
    return len(keep)


def write_json(data: dict[str, Any], out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    tmp.replace(out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="step", required=True)
    grids = sub.add_parser("offgrid-grids")
    grids.add_argument("--db", type=Path, required=True)
    grids.add_argument("--dir", type=Path, required=True)
    grids.add_argument("--jobs", type=int, default=2)
    check = sub.add_parser("offgrid")
    check.add_argument("--model", type=Path, required=True)
    check.add_argument("--db", type=Path, required=True)
    check.add_argument("--dir", type=Path, required=True)
    check.add_argument("--refine", type=int, default=8)
    check.add_argument("--out", type=Path, required=True)
    held = sub.add_parser("loso")
    held.add_argument("--dataset", type=Path, required=True)
    held.add_argument("--db", type=Path, required=True)
    held.add_argument("--model", default="mlp")
    held.add_argument("--top-ranks", type=int, default=None)
    held.add_argument("--jobs", type=int, default=2)
    held.add_argument("--out", type=Path, required=True)
    regret = sub.add_parser("loso-regret")
    regret.add_argument("--train-json", type=Path, required=True)
    regret.add_argument("--db", type=Path, required=True)
    regret.add_argument("--out", type=Path, required=True)
    partial = sub.add_parser("grid-partial")
    partial.add_argument("--build-json", type=Path, required=True)
    partial.add_argument("--train-json", type=Path, required=True)
    partial.add_argument("--db", type=Path, required=True)
    partial.add_argument("--grid-db", type=Path, required=True)
    partial.add_argument("--out", type=Path, required=True)
    subset = sub.add_parser("grid-subset")
    subset.add_argument("--grid-db", type=Path, required=True)
    subset.add_argument("--table", type=Path, required=True)
    subset.add_argument("--radii", type=int, default=5)
    subset.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    if args.step == "offgrid-grids":
        offgrid_grids(args.db, args.dir, args.jobs)
    elif args.step == "offgrid":
        write_json(offgrid(args.model, args.db, args.dir, args.refine), args.out)
    elif args.step == "grid-partial":
        result = grid_partial(args.build_json, args.train_json, args.db, args.grid_db)
        print(
            f"{result['searches_with_grid']}/{result['searches']} searches with a complete grid: "
            f"search answer / grid best mean {result['search_ratio_mean']}, min "
            f"{result['search_ratio_min']}; LOSO regret vs the grid mean "
            f"{result['loso_regret_mean']}, max {result['loso_regret_max']}"
        )
        write_json(result, args.out)
    elif args.step == "grid-subset":
        n = grid_subset(args.grid_db, args.table, args.radii, args.out)
        print(f"{args.out}: the {n} point(s) whose grid is complete in {args.grid_db}")
    elif args.step == "loso":
        write_json(loso(args.dataset, args.db, args.model, args.top_ranks, args.jobs), args.out)
    else:
        result = loso_regret(args.train_json, args.db)
        print(
            f"LOSO against the best run known at each point: {result['good']}/{result['runs']} "
            f"good, regret mean {result['regret_mean']:.3%}, max {result['regret_max']:.3%}"
        )
        write_json(result, args.out)


if __name__ == "__main__":
    main()
