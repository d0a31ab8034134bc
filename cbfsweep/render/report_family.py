"""The report's section on a scenario family: the table built by search and its models checked.

``cbfsweep report --db FAMILY_DB --family DIR`` writes this section from the files that
``make family`` (and ``make family-grid``) leave in ``DIR`` (docs/search.md, "The default
family"), each read if present:

- ``build.json`` (required): ``cbfsweep build-dataset --json`` — every search's answer and the
  simulations it spent against the brute-force grid;
- ``train_<kind>.json``: ``cbfsweep train --loso --json`` of the search-built table;
  ``loso_<kind>.json``: the same folds scored against every run the database holds at their
  point (``cbfsweep loso-regret --json``, for a database without a grid);
- ``offgrid.json``: the off-grid check points (``cbfsweep offgrid --json``);
- ``grid_train_mlp.json`` and ``search_vs_grid_mlp.json``: leave-one-scenario-out against the
  brute-force grid of a model of the grid's table and of the search's (``make family-grid``);
- ``gains.skops``: the family's model, drawn as κ1, κ2 over the first two scenario features at
  one radius.

The goals' thresholds are :data:`BUDGET_GOAL` and :data:`REGRET_GOAL` here, and those of the
off-grid check (:data:`~cbfsweep.search.offgrid.OFF_GRID_GOAL`, ``REFINED_GOAL``); the
verdicts are computed here from the figures, not copied from the inputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..exceptions import ConfigError
from ..pipeline.surrogate import GainModel
from ..results.json_files import check_shape, read_json_file
from ..results.store import Store
from ..search.offgrid import OFF_GRID_GOAL, REFINED_GOAL
from .family_figures import figure_family_gains
from .report_tables import provenance_table
from .report_writer import Figure, Report, check_out_dir, write_pages, write_whole

#: The search-built table's simulations ≤ this fraction of the brute-force grid's.
BUDGET_GOAL = 0.15
#: A model of the search-built table within this LOSO regret of one of the grid's table.
REGRET_GOAL = 0.01
MODEL_KINDS = ("mlp", "gp", "interp")
_FIXED = {"r_o", "k1", "k2", "scenario_hash"}


@dataclass
class FamilyInputs:
    """The files of a family folder, read and checked (``None``: not there)."""

    folder: Path
    build: dict[str, Any]
    train: dict[str, dict[str, Any]] = field(default_factory=dict)
    loso: dict[str, dict[str, Any]] = field(default_factory=dict)
    offgrid: dict[str, Any] | None = None
    grid_loso: dict[str, Any] | None = None
    search_vs_grid: dict[str, Any] | None = None
    model: GainModel | None = None


#: The fields this module reads from each file, and their types (``results.json_files``).
_FOLD = {"scenario_hash": "string", "r_o": "number", "k1": "number", "k2": "number"}
_OFFGRID_NUMBERS = (
    *("obstacle_phase", "t_move", "r_o", "k1", "k2", "ratio"),
    *("refined_k1", "refined_k2", "refined_ratio", "grid_best_k1", "grid_best_k2"),
)
SHAPES: dict[str, dict[str, Any]] = {
    "build": {
        "per_search": [
            {"r_o": "number", "k1?": "number?", "k2?": "number?", "simulations": "integer"}
        ],
        "simulations": "integer",
        "grid_runs": "integer",
        "fraction": "number",
        "features": ["string"],
        "strategy": "string",
    },
    "train": {"loso": "any", "loso_folds": [{**_FOLD, "good_run": "boolean"}]},
    "loso": {"folds": [{"scenario_hash": "string", "r_o": "number", "regret?": "number?"}]},
    "offgrid": {
        "points": [
            dict.fromkeys(_OFFGRID_NUMBERS, "number")
            | {"good_run": "boolean", "simulations": "integer"}
        ],
        "refine": "integer",
    },
    "grid_loso": {"loso": {"regret_mean": "number"}},
}


def _read_json(path: Path, shape: str) -> dict[str, Any]:
    data: dict[str, Any] = check_shape(read_json_file(path), SHAPES[shape], source=str(path))
    return data


def _check_features(
    path: Path, shape_field: str, records: Sequence[dict[str, Any]], names: Sequence[str]
) -> None:
    """Each record's scenario features (its own ``features`` object, else its own keys) that
    are there are numbers."""
    for index, record in enumerate(records):
        given = record.get("features")
        source = given if isinstance(given, dict) else record
        for name in names:
            if name in source:
                field = f"{shape_field}[{index}].{name}"
                check_shape(source[name], "number", source=str(path), field=field)


def read_family(folder: Path | str) -> FamilyInputs:
    """Read the family folder; only ``build.json`` is required.

    Raises:
        ConfigError: ``folder`` is not a folder, lacks ``build.json``, or a file in it is not
            what its command writes.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(
            f"{{family}} {folder}: not a folder (make family writes results/family)",
            field="family",
            value=str(folder),
        )
    build_path = folder / "build.json"
    if not build_path.is_file():
        raise ConfigError(
            f"{{family}} {folder}: no build.json (cbfsweep build-dataset --json)",
            field="family",
            value=str(folder),
        )
    build = _read_json(build_path, "build")
    _check_features(build_path, "per_search", build["per_search"], build["features"])
    inputs = FamilyInputs(folder, build)
    for kind in MODEL_KINDS:
        if (folder / f"train_{kind}.json").is_file():
            train_path = folder / f"train_{kind}.json"
            inputs.train[kind] = _read_json(train_path, "train")
            _check_features(
                train_path, "loso_folds", inputs.train[kind]["loso_folds"], build["features"]
            )
        if (folder / f"loso_{kind}.json").is_file():
            inputs.loso[kind] = _read_json(folder / f"loso_{kind}.json", "loso")
    if (folder / "offgrid.json").is_file():
        inputs.offgrid = _read_json(folder / "offgrid.json", "offgrid")
    if (folder / "grid_train_mlp.json").is_file():
        inputs.grid_loso = _read_json(folder / "grid_train_mlp.json", "grid_loso")
    if (folder / "search_vs_grid_mlp.json").is_file():
        inputs.search_vs_grid = _read_json(folder / "search_vs_grid_mlp.json", "grid_loso")
    if (folder / "gains.skops").is_file():
        inputs.model = GainModel.load(folder / "gains.skops")
    return inputs


def _features_of(record: dict[str, Any], names: Sequence[str]) -> dict[str, float]:
    given = record.get("features")
    source = given if isinstance(given, dict) else record
    return {name: float(source[name]) for name in names if name in source}


def searches_table(build: dict[str, Any]) -> pd.DataFrame:
    """One row per (scenario point, r_o): the search's answer and what it cost."""
    names = list(build["features"])
    rows = []
    for search in build["per_search"]:
        rows.append(
            {
                **_features_of(search, names),
                "r_o [m]": float(search["r_o"]),
                "κ1": float(search["k1"]) if search.get("k1") is not None else math.nan,
                "κ2": float(search["k2"]) if search.get("k2") is not None else math.nan,
                "outcome": search.get("outcome"),
                "simulations": int(search["simulations"]),
                "warm start from": search.get("warm_from"),
            }
        )
    return pd.DataFrame(rows)


def cost_table(build: dict[str, Any]) -> pd.DataFrame:
    fraction = float(build["fraction"])
    return pd.DataFrame(
        [
            {
                "strategy": build["strategy"],
                "warm start": build.get("warm_start"),
                "budget per search": build.get("budget"),
                "searches": len(build["per_search"]),
                "good answers": build.get("found_good"),
                "simulations": int(build["simulations"]),
                "brute-force grid": int(build["grid_runs"]),
                "fraction": fraction,
                f"goal ≤ {BUDGET_GOAL:.0%}": "met" if fraction <= BUDGET_GOAL else "not met",
            }
        ]
    )


def loso_summary(inputs: FamilyInputs) -> pd.DataFrame:
    """Per model: held-out runs, good runs, regret against the runs known at each point."""
    rows = []
    for kind, train in inputs.train.items():
        folds = train["loso_folds"]
        good = sum(bool(f["good_run"]) for f in folds)
        regrets = [
            float(f["regret"])
            for f in inputs.loso.get(kind, {}).get("folds", [])
            if f.get("regret") is not None and not math.isnan(float(f["regret"]))
        ]
        rows.append(
            {
                "model": kind,
                "held-out runs": len(folds),
                "good runs": good,
                "regret mean (known runs)": float(np.mean(regrets)) if regrets else math.nan,
                "regret max (known runs)": float(np.max(regrets)) if regrets else math.nan,
            }
        )
    return pd.DataFrame(rows)


def loso_points(inputs: FamilyInputs) -> pd.DataFrame:
    """Per held-out (point, r_o): each model's gains, whether good, and its regret."""
    names = list(inputs.build["features"])
    rows: dict[tuple[Any, ...], dict[str, Any]] = {}
    for kind, train in inputs.train.items():
        regrets = {
            (f["scenario_hash"], round(float(f["r_o"]), 9)): f.get("regret")
            for f in inputs.loso.get(kind, {}).get("folds", [])
        }
        for fold in train["loso_folds"]:
            key = (fold["scenario_hash"], round(float(fold["r_o"]), 9))
            row = rows.setdefault(key, {**_features_of(fold, names), "r_o [m]": key[1]})
            row[f"{kind} κ1, κ2"] = f"({float(fold['k1']):.4g}, {float(fold['k2']):.4g})"
            row[f"{kind} good"] = bool(fold["good_run"])
            regret = regrets.get(key)
            row[f"{kind} regret"] = float(regret) if regret is not None else math.nan
    return pd.DataFrame(list(rows.values()))


def _pairs(frame: pd.DataFrame, first: str, second: str, form: str) -> list[str]:
    return [f"({a:{form}}, {b:{form}})" for a, b in zip(frame[first], frame[second], strict=True)]


def offgrid_table(offgrid: dict[str, Any]) -> tuple[pd.DataFrame, str]:
    """The off-grid check points and the verdict of both goals."""
    points = pd.DataFrame(offgrid["points"])
    refine = int(offgrid["refine"])
    table = pd.DataFrame(
        {
            "obstacle_phase": points["obstacle_phase"],
            "t_move [s]": points["t_move"],
            "r_o [m]": points["r_o"],
            "predicted κ1, κ2": _pairs(points, "k1", "k2", ".4g"),
            "good run": points["good_run"].astype(bool),
            "score / grid best": points["ratio"].astype(float),
            f"--refine {refine} κ1, κ2": _pairs(points, "refined_k1", "refined_k2", ".4g"),
            "refined / grid best": points["refined_ratio"].astype(float),
            "simulations": points["simulations"].astype(int),
            "grid best κ1, κ2": _pairs(points, "grid_best_k1", "grid_best_k2", "g"),
        }
    )
    worst = float(table["score / grid best"].min())
    plain = bool(table["good run"].all()) and worst >= OFF_GRID_GOAL
    refined = float(table["refined / grid best"].min()) >= REFINED_GOAL
    verdict = (
        f"Goal 1 (every prediction a good run, score ≥ {OFF_GRID_GOAL:g} of the grid's best): "
        f"{'met' if plain else 'not met'} (worst {float(table['score / grid best'].min()):.3f}). "
        f"Goal 2 (--refine {refine} ≥ {REFINED_GOAL:g}): {'met' if refined else 'not met'} "
        f"(worst {float(table['refined / grid best'].min()):.3f})."
    )
    return table, verdict


def grid_comparison(inputs: FamilyInputs) -> pd.DataFrame | None:
    """LOSO regret against the brute-force grid: a model of the grid's table and the search's."""
    if inputs.grid_loso is None or inputs.search_vs_grid is None:
        return None
    grid, search = inputs.grid_loso["loso"], inputs.search_vs_grid["loso"]
    gap = float(search["regret_mean"]) - float(grid["regret_mean"])
    rows = [
        {"table": name, **{k: data.get(k) for k in ("runs", "good", "regret_mean", "regret_max")}}
        for name, data in (("brute-force grid", grid), ("search-built", search))
    ]
    frame = pd.DataFrame(rows)
    frame[f"goal: within {REGRET_GOAL:.0%}"] = ["", "met" if gap <= REGRET_GOAL else "not met"]
    return frame


def add_family(report: Report, inputs: FamilyInputs) -> None:
    """Add the family's tables and figures to ``report``."""
    build = inputs.build
    searches = searches_table(build)
    fraction = float(build["fraction"])
    report.notes.append(
        f"Family {build.get('family', '')}: {len(searches)} searches "
        f"({build.get('points', '?')} scenario points × {build.get('radii', '?')} radii), "
        f"{int(build['simulations'])} simulations against {int(build['grid_runs'])} for the "
        f"brute-force grid ({fraction:.1%})."
    )
    report.tables.append(
        (
            "Family: simulations spent against the brute-force grid",
            f"cbfsweep build-dataset: one real search per (scenario point, r_o); the goal is "
            f"at most {BUDGET_GOAL:.0%} of the grid's runs.",
            cost_table(build),
        )
    )
    report.tables.append(
        (
            "Family: the table's points and each search's answer",
            "Rank 1 of the training table at every (scenario point, r_o): the gains the search "
            "returned, their outcome, the simulations it spent and the search it started from.",
            searches,
        )
    )
    if inputs.model is not None and inputs.model.metadata.scenario_features:
        caption = figure_family_gains(inputs.model, searches, report.out_dir / "family_gains.png")
        report.figures.append(
            Figure("family_gains.png", "Family: predicted gains over the scenario", caption)
        )
    if inputs.train:
        report.tables.append(
            (
                "Family: leave-one-scenario-out",
                "Each scenario point held out in turn, the model refitted on the others, its "
                "gains simulated at the point. Regret = 1 − score / best, scored together with "
                "every run the database holds at that point and radius (without a brute-force "
                "grid; against the grid: the comparison below).",
                loso_summary(inputs),
            )
        )
        report.tables.append(
            (
                "Family: leave-one-scenario-out per point",
                "Per held-out point and radius: each model's gains, whether the run was good, "
                "its regret.",
                loso_points(inputs),
            )
        )
    if inputs.offgrid is not None:
        table, verdict = offgrid_table(inputs.offgrid)
        report.notes.append(verdict)
        report.tables.append(
            (
                "Family: off-grid check points",
                "Points inside the family's ranges, off its grid. The predicted gains (no "
                "refinement) and predict --refine are each scored together with a 196-run gain "
                "grid at that point, as a fraction of its best. " + verdict,
                table,
            )
        )
    comparison = grid_comparison(inputs)
    if comparison is not None:
        report.tables.append(
            (
                "Family: search-built table against the brute-force grid",
                "Leave-one-scenario-out regret against the brute-force grid's best, of an MLP "
                "trained on the grid's table and of one trained on the search's table.",
                comparison,
            )
        )


def build_family_report(store: Store, out_dir: Path | str, family: Path | str) -> Report:
    """The report of a family folder (``cbfsweep report --family DIR``), from ``store``.

    Read and checked before anything is written; the folder is replaced whole or not at all.

    Raises:
        ConfigError: As :func:`read_family`, or ``out_dir`` cannot hold a report.
    """
    inputs = read_family(family)
    out = check_out_dir(out_dir, keep=(store.path, store.trajectory_dir, inputs.folder))

    def write(staging: Path) -> Report:
        report = Report(staging, scenario_note=f"family {inputs.build.get('family', '')}")
        add_family(report, inputs)
        report.tables.append(
            ("Provenance", "Sweeps stored in the database.", provenance_table(store))
        )
        write_pages(report, store.path)
        return report

    return write_whole(out, write, shown=out_dir)


__all__ = [
    "OFF_GRID_GOAL",
    "REFINED_GOAL",
    "FamilyInputs",
    "add_family",
    "build_family_report",
    "read_family",
]
