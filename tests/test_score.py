"""The scores table of a database: hand-computed values, one transaction, ranking, agreement."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from model_db import FakeRun, build_db

from cbfsweep.exceptions import ConfigError, StoreError
from cbfsweep.results.score import (
    outcome_counts,
    ranked_runs,
    ranking_agreement,
    scoring_inputs,
    write_scores,
)
from cbfsweep.results.store import Store

# r_o = 0.1: two good runs (efforts 100, 200; tsep 2, 1), one collided (cheap but worthless),
# one failed; r_o = 0.2: one good, one stalled.
RUNS = [
    FakeRun(0.1, 10, 10, "good", ctrl_effort=100.0, ctrl_effort_dyn=40.0, track_sep=2.0),
    FakeRun(0.1, 20, 10, "good", ctrl_effort=200.0, ctrl_effort_dyn=10.0, track_sep=1.0),
    FakeRun(0.1, 1, 1, "collided", ctrl_effort=50.0, ctrl_effort_dyn=5.0, track_sep=0.1),
    FakeRun(0.1, 3, 3, "failed"),
    FakeRun(0.2, 10, 10, "good", ctrl_effort=300.0, ctrl_effort_dyn=30.0, track_sep=3.0),
    FakeRun(0.2, 10, 100, "stalled", ctrl_effort=30.0, ctrl_effort_dyn=3.0, track_sep=0.3),
]


@pytest.fixture()
def db(tmp_path: Path) -> Path:
    return build_db(tmp_path / "fixture.sqlite", RUNS)


def _scores(store: Store) -> dict[tuple[float, float, float], float]:
    frame = store.query(
        "SELECT r.r_o, r.k1, r.k2, s.score FROM scores s JOIN runs r USING (run_id)"
    )
    return {(r.r_o, r.k1, r.k2): r.score for r in frame.itertuples()}


def test_scores_match_the_hand_computed_example(db: Path):
    with Store.open(db) as store:
        summary = write_scores(store)
        scores = _scores(store)
    assert summary.runs == 6 and summary.good == 3
    # minima over the good runs of r_o = 0.1: effort 100, tsep 1
    assert scores[(0.1, 10, 10)] == pytest.approx(0.5 * 100 / 100 + 0.5 * 1 / 2)
    assert scores[(0.1, 20, 10)] == pytest.approx(0.5 * 100 / 200 + 0.5 * 1 / 1)
    assert scores[(0.1, 1, 1)] == 0.0 and scores[(0.1, 3, 3)] == 0.0
    assert scores[(0.2, 10, 10)] == 1.0 and scores[(0.2, 10, 100)] == 0.0


def test_dyn_effort_and_global_normalisation_change_the_scores(db: Path):
    with Store.open(db) as store:
        write_scores(store, effort="ctrl_effort_dyn", normalise="global")
        scores = _scores(store)
        settings = store.query("score_settings")
    # global minima over the three good runs: effort_dyn 10, tsep 1
    assert scores[(0.1, 10, 10)] == pytest.approx(0.5 * 10 / 40 + 0.5 * 1 / 2)
    assert scores[(0.1, 20, 10)] == pytest.approx(1.0)
    assert scores[(0.2, 10, 10)] == pytest.approx(0.5 * 10 / 30 + 0.5 * 1 / 3)
    assert settings.to_dict(orient="records")[0] | {"scored_at": None} == {
        "effort": "ctrl_effort_dyn",
        "normalise": "global",
        "runs": 6,
        "scored_at": None,
    }


def test_rescoring_replaces_every_row(db: Path):
    with Store.open(db) as store:
        write_scores(store)
        write_scores(store, effort="ctrl_effort_dyn")
        rows = store.query("SELECT effort, COUNT(*) AS n FROM scores GROUP BY effort")
    assert rows.to_dict(orient="records") == [{"effort": "ctrl_effort_dyn", "n": 6}]


def test_a_failed_write_leaves_the_previous_scores(db: Path):
    """The insert fails after the delete went through (a trigger aborts it): nothing changes."""
    with Store.open(db) as store:
        write_scores(store)
        before = _scores(store)
        store.connection.execute(
            "CREATE TEMP TRIGGER refuse_scores BEFORE INSERT ON main.scores "
            "BEGIN SELECT RAISE(ABORT, 'disk I/O error (simulated)'); END"
        )
        with pytest.raises(StoreError, match="cannot write the scores table"):
            write_scores(store, effort="ctrl_effort_dyn")
        assert _scores(store) == before
        assert set(store.query("SELECT DISTINCT effort FROM scores")["effort"]) == {"ctrl_effort"}


def test_bad_choices_are_refused_before_writing(db: Path):
    with Store.open(db) as store:
        with pytest.raises(ConfigError, match="effort must be one of"):
            write_scores(store, effort="torque")
        with pytest.raises(ConfigError, match="normalise must be one of"):
            write_scores(store, normalise="radius")
        assert store.query("SELECT COUNT(*) AS n FROM scores")["n"].iloc[0] == 0


def test_an_empty_database_has_nothing_to_score(tmp_path: Path):
    with (
        Store.create_or_open(tmp_path / "empty.sqlite") as store,
        pytest.raises(StoreError, match="no runs to score"),
    ):
        write_scores(store)


def test_outcome_counts_match_pandas(db: Path):
    with Store.open(db) as store:
        counts = outcome_counts(store).set_index("r_o")
        runs = store.runs_frame()
    expected = runs.groupby("r_o")["status"].value_counts().unstack(fill_value=0)
    for r_o, row in counts.iterrows():
        assert row["runs"] == (runs["r_o"] == r_o).sum()
        for status in ("good", "collided", "stalled", "diverged", "failed"):
            assert row[status] == expected.loc[r_o].get(status, 0)


def test_ranking_breaks_ties_by_smaller_gains(tmp_path: Path):
    same = {"ctrl_effort": 100.0, "ctrl_effort_dyn": 10.0, "track_sep": 1.0}
    runs = [
        FakeRun(0.3, 30, 10, **same),
        FakeRun(0.3, 10, 30, **same),
        FakeRun(0.3, 10, 20, **same),
        FakeRun(0.3, 5, 5, ctrl_effort=300.0, track_sep=3.0),
    ]
    with Store.open(build_db(tmp_path / "ties.sqlite", runs)) as store:
        write_scores(store)
        ranked = ranked_runs(store)
        best = ranked_runs(store, rank_max=1)
    assert ranked[["k1", "k2", "rank"]].values.tolist() == [
        [10, 20, 1],
        [10, 30, 2],
        [30, 10, 3],
        [5, 5, 4],
    ]
    assert len(best) == 1 and best["k1"].iloc[0] == 10 and best["k2"].iloc[0] == 20


def test_ranking_agreement_of_the_two_efforts(db: Path):
    with Store.open(db) as store:
        agreement = ranking_agreement(scoring_inputs(store), k=1).set_index("r_o")
    row = agreement.loc[0.1]
    assert row["good"] == 2
    # total: (10,10) -> 0.75, (20,10) -> 0.75: tie, broken by smaller κ1 -> (10, 10)
    # dyn:   (10,10) -> 0.5*10/40 + 0.25 = 0.375, (20,10) -> 1.0 -> (20, 10)
    assert (row["best_k1"], row["best_k1_dyn"]) == (10, 20)
    assert not row["same_best"] and row["top_k_overlap"] == 0
    single = agreement.loc[0.2]
    assert single["good"] == 1 and np.isnan(single["kendall_tau"]) and single["same_best"]


def test_kendall_tau_is_one_when_the_efforts_are_proportional():
    rng = np.random.default_rng(1)
    effort = rng.uniform(1000, 2000, 12)
    runs = pd.DataFrame(
        {
            "scenario_hash": "x",
            "r_o": 0.2,
            "k1": np.arange(12.0) + 1,
            "k2": 10.0,
            "good_run": True,
            "ctrl_effort": effort,
            "ctrl_effort_dyn": effort / 30.0,
            "track_sep": rng.uniform(0.2, 1.0, 12),
        }
    )
    row = ranking_agreement(runs).iloc[0]
    assert row["kendall_tau"] == pytest.approx(1.0) and row["top_k_overlap"] == 5
