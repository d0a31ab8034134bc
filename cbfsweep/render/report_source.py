"""What a report shows: the scenario it draws and the scores it ranks by.

A database may hold several scenarios; a report draws one (:func:`choose_scenario`) and says
which (:func:`scenario_note`). Its scores are the ones ``cbfsweep score`` stored, or, when
nothing is stored yet, the default score computed in memory (:func:`score_source`,
:func:`scored_runs`).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..core.config import Scenario
from ..exceptions import ConfigError, StoreError
from ..pipeline.dataset import resolve_scenario_hash, scenario_differences
from ..results.score import grid_run_ids, ranked_runs, score_frame
from ..results.store import Store

logger = logging.getLogger(__name__)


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
        raise ConfigError(
            "give {scenario_hash} or {scenario_file} FILE, not both",
            inputs=("scenario_hash", "scenario_file"),
        )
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
    """The grid runs of one scenario (the largest one by default) with a ``score`` column.

    Grid runs are those of ``cbfsweep run`` (:func:`cbfsweep.results.score.grid_run_ids`): a run
    that
    only a search or ``validate`` added is not drawn. The score is the stored one
    (``cbfsweep score``; 0 for runs that are not good or have no stored score) when the
    ``scores`` table holds any, else the default score computed in memory over the scenario's
    runs, as ``cbfsweep score`` would store it (see :func:`score_source`).

    Raises:
        StoreError: The database has no runs, the scenario none, or none of them is a grid run.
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
    runs = runs[runs["run_id"].isin(grid_run_ids(store))]
    if runs.empty:
        raise StoreError(
            f"{store.path}: scenario {key!r} has no grid runs (only runs a search or validate "
            "added); run `cbfsweep run` on it first"
        )
    return runs.reset_index(drop=True)
