"""Sampled sweeps (``run --samples N --seed S``) and the robust score (``score --robust``).

Every gain pair must meet the same N plants (common random numbers), each sample must be a run
of its own whose plant is reproducible from (seed, index), a rerun must simulate nothing and
store nothing twice, and the robust score must follow its definition (docs/scoring.md): a pair
with an unsafe sample is not robust-safe unless alpha allows it, the margin makes a close
sample unsafe, and the score is the paper's score over the samples' means among the
robust-good pairs.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import Scenario, scenario_hash
from cbfsweep.core.uncertainty import uncertainty_from_table
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.dataset import robust_top_k, top_k
from cbfsweep.pipeline.grids import Grid
from cbfsweep.pipeline.samples import Samples, plan_samples
from cbfsweep.results.robust import RobustSettings, robust_table
from cbfsweep.results.score import normalised_scores
from cbfsweep.results.store import Store

runner = CliRunner()

BOX = {"payload_mass": [0.0, 3.0], "link_mass_scale": [0.9, 1.1]}
GRID_TOML = """
[grid]
name = "tiny"
r_o = [0.2]
k1 = [15, 70]
k2 = [5, 15]

[scenario]
t_move = 5.0
t_end = 6.0

[uncertainty]
payload_mass = [0.0, 3.0]
link_mass_scale = [0.9, 1.1]
"""


def test_samples_are_reproducible_and_shared_by_every_gain_pair():
    box = uncertainty_from_table(BOX)
    grid = Grid("g", (0.2, 0.3), (10.0, 20.0), (5.0,))
    base = Scenario(t_move=5.0, t_end=6.0)
    plan = plan_samples(grid, base, Samples(box, 3, seed=4))
    again = plan_samples(grid, base, Samples(box, 5, seed=4))
    other = plan_samples(grid, base, Samples(box, 3, seed=5))
    hashes = [scenario_hash(p.scenario) for p in plan.points]
    assert hashes[0] == scenario_hash(base) and plan.samples[0] is None  # the nominal point
    assert len(set(hashes)) == 4  # nominal + 3 distinct plants
    # sample i of seed S is the same plant however many are drawn; another seed, other plants
    assert hashes == [scenario_hash(p.scenario) for p in again.points][:4]
    assert not set(hashes[1:]) & {scenario_hash(p.scenario) for p in other.points}
    # every point runs every gain pair of the grid: the draws are paired
    specs = [sorted((s.r_o, s.k1, s.k2) for s in p.unique.values()) for p in plan.plans]
    assert all(s == specs[0] for s in specs) and len(specs[0]) == 4
    tags = [t for t in plan.samples if t is not None]
    assert [t.index for t in tags] == [0, 1, 2] and {t.nominal_hash for t in tags} == {hashes[0]}
    plants = [p.scenario.plant for p in plan.points[1:]]
    assert all(0.0 <= p.payload_mass <= 3.0 and 0.9 <= p.link_mass_scale <= 1.1 for p in plants)


@pytest.mark.parametrize(
    ("n", "seed", "field"), [(0, 0, "samples"), (2, -1, "seed"), (True, 0, "samples")]
)
def test_bad_sample_counts_and_seeds_are_refused(n: Any, seed: int, field: str):
    with pytest.raises(ConfigError) as info:
        Samples(uncertainty_from_table(BOX), n, seed)
    assert info.value.field == field


def _sampled_db(tmp_path: Path) -> tuple[Path, Path]:
    grid = tmp_path / "tiny.toml"
    grid.write_text(GRID_TOML)
    db = tmp_path / "s.sqlite"
    args = ["run", "--grid", str(grid), "--db", str(db), "--samples", "3", "--seed", "1"]
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    return grid, db


def test_a_sampled_sweep_stores_each_sample_as_a_run_and_resumes(tmp_path: Path):
    grid, db = _sampled_db(tmp_path)
    runs = json.loads(runner.invoke(app, ["runs", "--db", str(db), "--json"]).stdout)["runs"]
    assert len(runs) == 4 * 4 and len({r["run_id"] for r in runs}) == 16
    nominal = [r for r in runs if r["sample"] is None]
    sampled = [r for r in runs if r["sample"] is not None]
    assert len(nominal) == 4 and nominal[0]["plant"] is None
    by_sample: dict[int, set[str]] = {}
    for r in sampled:
        by_sample.setdefault(r["sample"], set()).add(json.dumps(r["plant"], sort_keys=True))
        assert 0.0 <= r["plant"]["payload_mass"] <= 3.0
    assert sorted(by_sample) == [0, 1, 2] and all(len(v) == 1 for v in by_sample.values())
    # the plant of sample i is the draw (seed 1, i) of the table
    box = uncertainty_from_table(BOX)
    for i, plants in by_sample.items():
        assert json.loads(next(iter(plants)))["payload_mass"] == box.sample(1, i)["payload_mass"]
    again = runner.invoke(
        app, ["run", "--grid", str(grid), "--db", str(db), "--samples", "3", "--seed", "1"]
    )
    assert again.exit_code == 0 and "nothing to do" in again.stdout, again.output
    more = runner.invoke(
        app,
        ["run", "--grid", str(grid), "--db", str(db), "--samples", "4", "--seed", "1", "--json"],
    )
    assert json.loads(more.stdout)["simulated"] == 4  # only sample 3's runs are new
    out = tmp_path / "runs.parquet"
    assert runner.invoke(app, ["export", "--db", str(db), "--out", str(out)]).exit_code == 0
    exported = pd.read_parquet(out)
    assert exported["sample"].isna().sum() == 4 and set(exported["sample"].dropna()) == {0, 1, 2, 3}
    first = exported[exported["sample"] == 0]["plant"].unique()
    assert len(first) == 1 and json.loads(first[0]) == by_sample_plant(by_sample, 0)
    with Store.open(db, read_only=True) as store:
        assert len(store.runs_frame()) == 20
        # the nominal training table does not see the sampled plants
        assert store.query("scenario_hashes", {})["scenario_hash"].tolist() == [
            runs[0]["scenario_hash"] if runs[0]["sample"] is None else nominal[0]["scenario_hash"]
        ]


def by_sample_plant(by_sample: dict[int, set[str]], index: int) -> dict[str, float]:
    return json.loads(next(iter(by_sample[index])))


def test_score_robust_judges_the_samples_and_dataset_ranks_by_it(tmp_path: Path):
    _, db = _sampled_db(tmp_path)
    result = runner.invoke(app, ["score", "--db", str(db), "--robust", "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["score"] == "robust" and payload["samples"] == 3 and payload["pairs"] == 4
    with Store.open(db, read_only=True) as store:
        table = robust_table(store)
        runs = store.runs_frame()
        samples = store.sample_frame()
    sampled = runs[runs["scenario_hash"].isin(samples["scenario_hash"])]
    for row in table.itertuples():
        mine = sampled[(sampled["k1"] == row.k1) & (sampled["k2"] == row.k2)]
        assert len(mine) == 3
        safe = (mine["status"] != "collided") & mine["status"].isin(["good", "stalled"])
        assert row.safe_fraction == pytest.approx(safe.mean(), abs=1e-15)
        assert row.worst_clearance == mine["min_clearance"].min()
        assert row.robust_safe == bool(safe.all())
        assert row.mean_effort == pytest.approx(mine["ctrl_effort"].mean(), rel=1e-15)
    good = table["robust_good"].to_numpy(bool)
    expected = normalised_scores(
        table["mean_effort"].to_numpy(float), table["mean_track_sep"].to_numpy(float), good
    )
    assert np.array_equal(table["score"].to_numpy(float), expected)
    assert (table.loc[~good, "score"] == 0).all()
    out = tmp_path / "robust.csv"
    made = runner.invoke(app, ["dataset", "--db", str(db), "--robust", "--out", str(out)])
    assert made.exit_code == 0, made.output
    written = pd.read_csv(out)
    best = table[good].sort_values(["score", "k1", "k2"], ascending=[False, True, True])
    assert written[["k1", "k2"]].to_numpy().tolist() == best[["k1", "k2"]].to_numpy().tolist()
    with Store.open(db, read_only=True) as store:
        assert robust_top_k(store, 1)["rank"].tolist() == ([1] if good.any() else [])
        nominal = top_k(store, 5)  # the paper's table: nominal runs only
    assert len(nominal) <= 4


def test_the_report_sets_the_nominal_best_against_the_robust_best(tmp_path: Path):
    _, db = _sampled_db(tmp_path)
    assert runner.invoke(app, ["score", "--db", str(db)]).exit_code == 0
    before = runner.invoke(app, ["report", "--db", str(db), "--out", str(tmp_path / "a")])
    assert before.exit_code == 0, before.output
    text = (tmp_path / "a" / "report.md").read_text()
    assert "no robust scores: `cbfsweep score --robust`" in text and "## Robustness" not in text
    assert runner.invoke(app, ["score", "--db", str(db), "--robust"]).exit_code == 0
    after = runner.invoke(app, ["report", "--db", str(db), "--out", str(tmp_path / "b")])
    assert after.exit_code == 0, after.output
    text = (tmp_path / "b" / "report.md").read_text()
    section = text.split("## Robustness: nominal-best against robust-best gains")[1]
    row = next(line for line in section.splitlines() if line.startswith("| 0.2 |"))
    with Store.open(db, read_only=True) as store:
        robust = robust_top_k(store, 1)  # (70, 15) keeps 3 cm over these 3 plants
        nominal = top_k(store, 1)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == f"({nominal['k1'][0]:g}, {nominal['k2'][0]:g})"
    assert cells[5] == f"({robust['k1'][0]:g}, {robust['k2'][0]:g})"
    assert (tmp_path / "b" / "robust_clearance.png").stat().st_size > 10_000


class _Frames:
    """A store whose queries answer from frames (the robust score's inputs)."""

    def __init__(self, samples: pd.DataFrame, nominal: pd.DataFrame) -> None:
        self.frames = {"sample_runs": samples, "ranked_runs": nominal}

    def query(self, name: str, params: Any = None) -> pd.DataFrame:
        return self.frames[name].copy()


def _runs(clearances: list[float], statuses: list[str], k1: float = 10.0) -> pd.DataFrame:
    n = len(clearances)
    return pd.DataFrame(
        {
            "nominal_hash": "n",
            "seed": 0,
            "sample": range(n),
            "run_id": [f"r{k1}-{i}" for i in range(n)],
            "r_o": 0.2,
            "k1": k1,
            "k2": 5.0,
            "status": statuses,
            "good_run": [s == "good" for s in statuses],
            "collided": [s == "collided" for s in statuses],
            "min_clearance": clearances,
            "min_clearance_arm": math.nan,
            "collided_arm": None,
            "min_clearance_mesh": math.nan,
            "ctrl_effort": np.arange(1.0, n + 1) * k1,
            "ctrl_effort_dyn": 1.0,
            "track_sep": 2.0,
        }
    )


def _nominal(k1s: list[float]) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "scenario_hash": "n",
            "r_o": 0.2,
            "k1": k1s,
            "k2": 5.0,
            "run_id": [f"nom{k}" for k in k1s],
            "status": "good",
            "good_run": True,
            "grid_run": True,
            "min_clearance": 0.05,
            "min_clearance_arm": math.nan,
            "collided_arm": None,
            "min_clearance_mesh": math.nan,
        }
    )


def test_alpha_margin_and_cvar_follow_their_definitions():
    one_bad = _runs([0.03, -0.01, 0.04, 0.02], ["good", "collided", "good", "stalled"])
    all_ok = _runs([0.01, 0.05, 0.06, 0.07], ["good"] * 4, k1=20.0)
    store = _Frames(pd.concat([one_bad, all_ok], ignore_index=True), _nominal([10.0, 20.0]))
    strict = robust_table(store).set_index("k1")
    assert strict.loc[10.0, "safe_fraction"] == 0.75 and not strict.loc[10.0, "robust_safe"]
    assert strict.loc[20.0, "robust_good"] and strict.loc[20.0, "score"] == 1.0
    assert strict.loc[10.0, "score"] == 0.0
    assert strict.loc[10.0, "worst_clearance"] == -0.01
    assert strict.loc[10.0, "cvar_clearance"] == -0.01  # ⌈0.1·4⌉ = 1 sample
    lenient = robust_table(store, RobustSettings(alpha=0.25)).set_index("k1")
    assert lenient.loc[10.0, "robust_safe"] and lenient.loc[10.0, "score"] > 0
    half = robust_table(store, RobustSettings(cvar_level=0.5)).set_index("k1")
    assert half.loc[20.0, "cvar_clearance"] == pytest.approx(0.03, abs=1e-15)
    # a 2 cm margin makes the 1 cm sample of (20, 5) unsafe
    margin = robust_table(store, RobustSettings(margin=0.02)).set_index("k1")
    assert margin.loc[20.0, "safe_fraction"] == 0.75 and not margin.loc[20.0, "robust_safe"]
    # a margin beyond the nominal run's own clearance (5 cm): no pair is robust-good
    far = robust_table(store, RobustSettings(alpha=0.9, margin=0.06)).set_index("k1")
    assert not far["robust_good"].any() and (far["score"] == 0).all()


def test_a_pair_with_fewer_samples_is_not_compared():
    full = _runs([0.03, 0.04, 0.05], ["good"] * 3)
    short = _runs([0.03, 0.04], ["good"] * 2, k1=20.0)
    store = _Frames(pd.concat([full, short], ignore_index=True), _nominal([10.0, 20.0]))
    table = robust_table(store).set_index("k1")
    assert table.loc[10.0, "robust_safe"] and not table.loc[20.0, "robust_safe"]


def test_sampling_options_are_checked_before_anything_is_written(tmp_path: Path):
    db = tmp_path / "x.sqlite"
    for args, message in [
        (["--seed", "3"], "--seed needs --samples N"),
        (["--samples", "2"], "--samples needs an [uncertainty] table"),
        (["--score-x"], "No such option"),
    ]:
        result = runner.invoke(app, ["run", "--grid", "smoke", "--db", str(db), *args])
        assert result.exit_code == 2 and message in result.output, result.output
        assert not db.exists()
    alpha = runner.invoke(app, ["score", "--db", str(db), "--alpha", "0.1"])
    assert alpha.exit_code == 2 and "--alpha needs --robust" in alpha.output


def test_a_version_4_database_is_read_as_it_is_and_upgraded_by_its_first_write(tmp_path: Path):
    import sqlite3

    _, db = _sampled_db(tmp_path)
    assert runner.invoke(app, ["score", "--db", str(db)]).exit_code == 0
    with sqlite3.connect(db) as connection:  # as schema version 4 left it
        for statement in (
            "DROP TABLE plant_samples",
            "DROP TABLE robust_scores",
            "ALTER TABLE scores DROP COLUMN margin",
            "UPDATE meta SET value = '4' WHERE key = 'schema_version'",
        ):
            connection.execute(statement)
    connection.close()
    before = db.read_bytes()
    with Store.open(db, read_only=True) as store:
        assert store.sample_frame().empty and len(store.runs_frame()) == 16
        assert len(store.query("scenario_hashes", {})) == 4  # no samples: four scenarios
    assert db.read_bytes() == before
    result = runner.invoke(app, ["score", "--db", str(db), "--margin", "0.01", "--json"])
    assert result.exit_code == 0, result.output
    with sqlite3.connect(db) as connection:
        version = connection.execute("SELECT value FROM meta WHERE key = 'schema_version'")
        assert version.fetchone()[0] == "5"
        margins = {m for (m,) in connection.execute("SELECT margin FROM scores")}
    connection.close()
    assert margins == {0.01}
