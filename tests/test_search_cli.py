"""``cbfsweep search`` and ``cbfsweep compare-search`` through typer's CliRunner."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_bad_input import run_main
from test_search_oracle import GAINS, RADII, write_sweep
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.pipeline.dataset import read_dataset
from cbfsweep.results.store import Store

runner = CliRunner()


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "grid.sqlite"
    with Store.create_or_open(path) as store:
        grid = [RunSpec(r, k1, k2) for r in RADII for k1, k2 in itertools.product(GAINS, GAINS)]
        write_sweep(store, "fixture", grid, Scenario())
    return path


def test_search_oracle_json(db: Path) -> None:
    result = runner.invoke(
        app, ["search", "--r-o", "0.2", "--db", str(db), "--oracle", "--gamma", "2", "--json"]
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert {"k1", "k2", "score", "simulations"} <= set(payload)
    assert (payload["k1"], payload["k2"]) == (5.0, 3.0)
    assert payload["oracle"] is True and "nearest in log-κ" in payload["oracle_rule"]
    assert payload["regret"] == pytest.approx(0.0)


@pytest.mark.parametrize("strategy", ["random", "tpe", "cmaes"])
def test_search_other_strategies(db: Path, strategy: str) -> None:
    args = ["search", "--r-o", "0.3", "--db", str(db), "--oracle", "--strategy", strategy]
    result = runner.invoke(app, [*args, "--budget", "6", "--seed", "1", "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["simulations"] <= 6 and payload["strategy"] == strategy


def test_search_readable_output_states_the_oracle_rule(db: Path) -> None:
    result = runner.invoke(app, ["search", "--r-o", "0.2", "--db", str(db), "--oracle"])
    assert result.exit_code == 0, result.output
    assert "best κ1 = " in result.stdout and "simulations" in result.stdout
    assert "nearest" in result.stdout


def test_search_all_radii_writes_the_training_table(db: Path, tmp_path: Path) -> None:
    out = tmp_path / "search.csv"
    args = ["search", "--all-radii", "--db", str(db), "--oracle", "--gamma", "2"]
    result = runner.invoke(app, [*args, "--out", str(out), "--top-k", "2", "--json"])
    assert result.exit_code == 0, result.output
    table = read_dataset(out)
    assert list(table.columns) == ["r_o", "k1", "k2", "score", "rank"]
    assert sorted(set(table["r_o"])) == list(RADII)
    assert table.groupby("r_o")["rank"].apply(list).tolist() == [[1, 2], [1, 2]]
    payload = json.loads(result.stdout)
    assert [p["r_o"] for p in payload["radii"]] == list(RADII)


def test_compare_search_writes_plot_and_table(db: Path, tmp_path: Path) -> None:
    args = ["compare-search", "--db", str(db), "--seeds", "2", "--budget", "8"]
    result = runner.invoke(app, [*args, "--out-dir", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert (tmp_path / "search_compare.png").stat().st_size > 10_000
    assert (tmp_path / "search_compare.csv").is_file()
    rows = payload["summary"]
    assert {(r["r_o"], r["strategy"]) for r in rows} == {
        (r, s) for r in RADII for s in ("greedy", "random", "tpe", "cmaes")
    }
    markdown = runner.invoke(app, [*args, "--out-dir", str(tmp_path), "--markdown"])
    assert markdown.exit_code == 0, markdown.output
    assert markdown.stdout.startswith("| r_o [m] | strategy |")


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--gamma", "0"], "gamma"),
        (["--gamma", "-2"], "gamma"),
        (["--i", "0"], "i must be"),
        (["--j", "0"], "j must be"),
        (["--ratio", "0"], "ratio"),
        (["--strategy", "simplex"], "unknown strategy 'simplex'"),
        (["--budget", "0"], "budget"),
        (["--strategy", "tpe", "--gamma", "3"], "greedy only"),
        (["--effort", "joules"], "effort"),
        (["--seed", "-1"], "seed"),
    ],
)
def test_search_bad_options_exit_2_with_one_line(db: Path, extra: list[str], message: str) -> None:
    result = runner.invoke(app, ["search", "--r-o", "0.2", "--db", str(db), "--oracle", *extra])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cbfsweep: error:")
    assert message in lines[0]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--r-o", "0.25", "--oracle"], "not a radius of the sweep"),
        (["--oracle"], "exactly one of --r-o"),
        (["--r-o", "0.2", "--all-radii", "--oracle"], "exactly one of --r-o"),
        (["--r-o", "-0.2"], "positive radius"),
    ],
)
def test_search_bad_radius_exit_2(db: Path, args: list[str], message: str) -> None:
    result = runner.invoke(app, ["search", "--db", str(db), *args])
    assert result.exit_code == 2
    assert message in result.stderr


def test_search_missing_database_exit_2(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["search", "--r-o", "0.2", "--db", str(tmp_path / "none.sqlite"), "--oracle"]
    )
    assert result.exit_code == 2
    assert result.stderr.startswith("cbfsweep: error:")


def test_compare_search_bad_options_exit_2(db: Path) -> None:
    for extra, message in [
        (["--strategies", "greedy,foo"], "unknown strategy 'foo'"),
        (["--seeds", "0"], "seeds"),
        (["--gamma", "0"], "gamma"),
    ]:
        result = runner.invoke(app, ["compare-search", "--db", str(db), *extra])
        assert result.exit_code == 2, extra
        assert message in result.stderr


def test_bad_options_leave_no_database_behind(tmp_path: Path) -> None:
    path = tmp_path / "new.sqlite"
    for extra in (["--gamma", "0"], ["--strategy", "nope"], ["--budget", "0"], ["--seed", "-3"]):
        result = runner.invoke(app, ["search", "--r-o", "0.2", "--db", str(path), *extra])
        assert result.exit_code == 2, extra
    assert not path.exists()


def _tree_digest(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (the database and its trajectory folder) and its SHA-256."""
    import hashlib

    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--r-o", "2.5"], "contains the start pose"),
        (["--r-o", "0.2", "--solver", "nope"], "solver"),
        (["--all-radii", "--grid", "nope"], "unknown grid"),
        (["--all-radii", "--out", "table.txt"], ".csv or .parquet"),
    ],
)
def test_search_refuses_bad_input_before_opening_the_database(
    db: Path, tmp_path: Path, extra: list[str], message: str
) -> None:
    import shutil

    folder = tmp_path / "stored"
    folder.mkdir()
    existing = folder / "grid.sqlite"
    shutil.copy(db, existing)
    before = _tree_digest(folder)
    new = tmp_path / "fresh" / "new.sqlite"
    for path in (existing, new):
        result = runner.invoke(app, ["search", "--db", str(path), *extra])
        assert result.exit_code == 2, result.output
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], lines
    assert _tree_digest(folder) == before
    assert not new.parent.exists()


@pytest.fixture(scope="module")
def collided_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Only collided runs (the synthetic quality collides below κ2 = 3)."""
    path = tmp_path_factory.mktemp("collided") / "grid.sqlite"
    with Store.create_or_open(path) as store:
        grid = [RunSpec(r, k1, k2) for r in RADII for k1 in GAINS for k2 in (1.0, 2.0)]
        write_sweep(store, "fixture", grid, Scenario())
    return path


def test_a_search_that_finds_no_good_run_says_so_and_exits_1(collided_db: Path) -> None:
    args = ["search", "--r-o", "0.2", "--db", str(collided_db), "--oracle"]
    text = runner.invoke(app, args)
    assert text.exit_code == 1, text.output
    assert "no good run found" in text.stdout and "best κ1" not in text.stdout
    as_json = runner.invoke(app, [*args, "--json"])
    assert as_json.exit_code == 1
    payload = json.loads(as_json.stdout)
    assert payload["found_good"] is False and payload["outcome"] == "collided"
    everywhere = runner.invoke(
        app,
        [*args[:1], "--all-radii", *args[3:], "--json", "--out", str(collided_db.parent / "t.csv")],
    )
    assert everywhere.exit_code == 1
    assert [p["found_good"] for p in json.loads(everywhere.stdout)["radii"]] == [False, False]
    assert json.loads(everywhere.stdout)["out"] is None
    assert not (collided_db.parent / "t.csv").exists()


def test_a_search_that_finds_a_good_run_says_found_good(db: Path) -> None:
    result = runner.invoke(app, ["search", "--r-o", "0.2", "--db", str(db), "--oracle", "--json"])
    assert result.exit_code == 0
    assert json.loads(result.stdout)["found_good"] is True


def test_compare_search_writes_under_results_by_default(
    db: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    args = ["compare-search", "--db", str(db), "--seeds", "1", "--budget", "4"]
    result = runner.invoke(app, [*args, "--strategies", "greedy,random", "--json"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "results" / "search").iterdir()) == [
        "search_compare.csv",
        "search_compare.png",
    ]
    assert not (tmp_path / "docs").exists()


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    r_o=st.one_of(
        st.sampled_from(["0.2", "0.3", "0.25", "2.5", "-1", "0", "nan", "0_2", "1e999"]),
        st.text(max_size=5),
    ),
    strategy=st.sampled_from(["greedy", "random", "nope", ""]),
    budget=st.one_of(st.none(), st.integers(min_value=-3, max_value=12), st.just(10**30)),
    gamma=st.one_of(st.none(), st.sampled_from(["2", "0", "-1", "inf", "1e-300"])),
    seed=st.one_of(st.none(), st.integers(min_value=-2, max_value=3), st.just(2**40)),
    effort=st.sampled_from([None, "ctrl_effort", "ctrl_effort_dyn", "joules"]),
)
def test_any_search_options_give_an_answer_or_one_error_line_and_change_nothing(
    db: Path, r_o, strategy, budget, gamma, seed, effort
) -> None:
    before = _tree_digest(db.parent)
    args = ["search", "--db", str(db), "--oracle", "--json", f"--r-o={r_o}"]
    args += [f"--strategy={strategy}"]
    for flag, value in (
        ("--budget", budget),
        ("--gamma", gamma),
        ("--seed", seed),
        ("--effort", effort),
    ):
        if value is not None:
            args.append(f"{flag}={value}")
    code, out, err = run_main(args)
    assert code in (0, 1, 2), (code, err)
    if code == 2:
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("cbfsweep: error: "), err
        assert out == ""
    else:
        payload = json.loads(out)
        assert payload["found_good"] is (code == 0)
    assert _tree_digest(db.parent) == before


def test_tune_greedy_on_a_single_radius_is_one_error_line(tmp_path: Path) -> None:
    """Leave-one-radius-out needs another radius: one line and exit 2, not an IndexError."""
    path = tmp_path / "one_radius.sqlite"
    with Store.create_or_open(path) as store:
        grid = [RunSpec(RADII[0], k1, k2) for k1, k2 in itertools.product(GAINS, GAINS)]
        write_sweep(store, "fixture", grid, Scenario())
    code, out, err = run_main(["compare-search", "--db", str(path), "--tune-greedy"])
    assert code == 2 and out == ""
    assert err.startswith("cbfsweep: error: ") and err.count("\n") == 1
    assert "at least 2 radii" in err and "has 1" in err
