"""Grids: the builtin sizes, TOML forms (lists, ranges, poles) and their validation."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cbfsweep.core.config import Scenario, load_scenario, run_id
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.grids import (
    BUILTIN,
    PAPER_GAINS,
    PAPER_RADII,
    Grid,
    grid_from_dict,
    grid_from_file,
    load_grid,
    pole_pairs,
)


def test_paper_grid_is_9_radii_by_14_by_14():
    grid = BUILTIN["paper"]
    assert len(grid.radii) == 9 and len(grid.k1s) == 14 and len(grid.k2s) == 14
    assert len(grid) == len(grid.specs()) == 1764


def test_paper_printed_is_the_paper_grid_without_015_and_20():
    printed, paper = BUILTIN["paper-printed"], BUILTIN["paper"]
    assert len(printed) == 8 * 13 * 13 == 1352
    assert set(paper.radii) - set(printed.radii) == {0.15}
    assert set(paper.k1s) - set(printed.k1s) == {20.0}
    assert set(paper.k2s) - set(printed.k2s) == {20.0}
    assert {(s.r_o, s.k1, s.k2) for s in printed.specs()} <= {
        (s.r_o, s.k1, s.k2) for s in paper.specs()
    }


def test_smoke_grid_is_small_and_inside_the_paper_grid():
    smoke = BUILTIN["smoke"]
    assert len(smoke) == 18
    assert set(smoke.radii) <= set(PAPER_RADII)
    assert set(smoke.k1s) <= set(PAPER_GAINS) and set(smoke.k2s) <= set(PAPER_GAINS)


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_specs_are_distinct_ordered_and_have_distinct_run_ids(name: str):
    grid = BUILTIN[name]
    specs = grid.specs()
    keys = [(s.r_o, s.k1, s.k2) for s in specs]
    assert keys == sorted(keys)
    assert len(set(keys)) == len(keys)
    ids = {run_id(Scenario(), s, "closed-form") for s in specs}
    assert len(ids) == len(specs)


def test_as_dict_round_trips():
    for grid in BUILTIN.values():
        again = grid_from_dict(grid.as_dict(), name="x")
        assert again == grid
        assert again.to_json() == grid.to_json()


def test_toml_lists_ranges_and_scenario(tmp_path: Path):
    path = tmp_path / "mine.toml"
    path.write_text(
        "[grid]\n"
        "r_o = {linspace = [0.1, 0.3, 3]}\n"
        "k1 = {logspace = [1, 100, 3]}\n"
        "k2 = [5, 50]\n"
        "[scenario]\n"
        "t_end = 3.0\n"
        "t_move = 2.5\n"
    )
    grid = grid_from_file(path)
    assert grid.name == "mine"
    assert grid.radii == (0.1, 0.2, 0.3)  # rounded to 12 significant digits: exact
    assert grid.k1s == (1.0, 10.0, 100.0)
    assert grid.k2s == (5.0, 50.0)
    assert len(grid) == 18
    assert load_grid(str(path)) == grid
    assert load_scenario(path) == Scenario(t_end=3.0, t_move=2.5)


def test_pole_form_gives_real_poles_and_collapses_swapped_pairs():
    k1s, k2s = pole_pairs([1, 2, 5], [1, 2, 5])
    assert len(k1s) == 6  # 9 ordered pairs, 3 of them swapped duplicates
    for k1, k2 in zip(k1s, k2s, strict=True):
        assert k2 * k2 >= 4 * k1 - 1e-12  # real ECBF poles
        disc = math.sqrt(max(k2 * k2 - 4 * k1, 0.0))
        p1, p2 = (k2 - disc) / 2, (k2 + disc) / 2
        assert p1 * p2 == pytest.approx(k1) and p1 + p2 == pytest.approx(k2)
    grid = grid_from_dict({"r_o": [0.2], "p1": [1, 2, 5], "p2": [1, 2, 5]}, name="poles")
    assert grid.paired and len(grid) == 6
    assert (10.0, 7.0) in grid.gain_pairs  # poles 2 and 5


def test_paired_lists_are_zipped():
    grid = grid_from_dict({"r_o": [0.2], "k1": [1, 4], "k2": [2, 4], "paired": True}, name="z")
    assert grid.gain_pairs == [(1.0, 2.0), (4.0, 4.0)]


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"r_o": [], "k1": [1], "k2": [1]}, "at least one value"),
        ({"r_o": [-0.1], "k1": [1], "k2": [1]}, "positive and finite"),
        ({"r_o": [0.1], "k1": [0], "k2": [1]}, "positive and finite"),
        ({"r_o": [0.1], "k1": [math.nan], "k2": [1]}, "positive and finite"),
        ({"r_o": [0.1], "k1": [1], "k2": [math.inf]}, "positive and finite"),
        ({"r_o": [0.1], "k1": ["a"], "k2": [1]}, "must be numbers"),
        ({"r_o": [0.1, 0.1], "k1": [1], "k2": [1]}, "more than once"),
        ({"r_o": [0.1], "k1": [1, 1], "k2": [1]}, "more than once"),
        ({"r_o": [0.1], "k1": [1]}, "needs k1 and k2"),
        ({"k1": [1], "k2": [1]}, "needs r_o"),
        ({"r_o": [0.1], "k1": [1], "k2": [1], "kappa": 3}, "unknown grid key"),
        ({"r_o": [0.1], "k1": [1], "p1": [1], "p2": [1]}, "not both"),
        ({"r_o": [0.1], "p1": [1]}, "needs both p1 and p2"),
        ({"r_o": {"linspace": [0.1, 0.2, 0]}, "k1": [1], "k2": [1]}, "positive integer"),
        ({"r_o": {"linspace": [0.1, 0.2]}, "k1": [1], "k2": [1]}, "[start, stop, n]"),
        ({"r_o": {"range": [0.1, 0.2, 2]}, "k1": [1], "k2": [1]}, "linspace"),
        ({"r_o": [0.1], "k1": {"logspace": [0, 2, 3]}, "k2": [1]}, "not exponents"),
        ({"r_o": [0.1], "k1": [1, 2], "k2": [1], "paired": True}, "same length"),
        ({"r_o": 0.1, "k1": [1], "k2": [1]}, "must be a list"),
    ],
)
def test_invalid_grids_are_refused_with_a_reason(table: dict[str, object], message: str):
    with pytest.raises(ConfigError, match="grid") as info:
        grid_from_dict(table, name="bad")
    assert message in str(info.value)


def test_unknown_grid_name_lists_the_builtins():
    with pytest.raises(ConfigError, match="paper, paper-printed, smoke"):
        load_grid("papr")


def test_grid_file_without_grid_table_is_refused(tmp_path: Path):
    path = tmp_path / "only_scenario.toml"
    path.write_text("[scenario]\nt_end = 3.0\n")
    with pytest.raises(ConfigError, match=r"no \[grid\] table"):
        load_grid(str(path))
    with pytest.raises(ConfigError, match="no such file"):
        load_grid(str(tmp_path / "missing.toml"))


def test_grid_is_frozen_and_validated_on_construction():
    grid = Grid("g", (0.1,), (1,), (2,))
    assert grid.radii == (0.1,) and isinstance(grid.k1s[0], float)
    with pytest.raises(AttributeError):
        grid.name = "other"  # type: ignore[misc]
    with pytest.raises(ConfigError, match="name"):
        Grid("", (0.1,), (1,), (2,))


# --- grids of absurd size, and random TOML never a traceback ---------------------------------

import contextlib  # noqa: E402
import tempfile  # noqa: E402

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from toml_strategies import toml_table  # noqa: E402

from cbfsweep.pipeline.grids import _GRID_KEYS, MAX_AXIS_VALUES, MAX_GRID_RUNS  # noqa: E402


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"r_o": {"linspace": [0.1, 0.5, 10**12]}, "k1": [1], "k2": [1]}, "MAX_AXIS_VALUES"),
        ({"r_o": [0.1], "k1": {"logspace": [1, 100, 10**30]}, "k2": [1]}, "MAX_AXIS_VALUES"),
        (
            {
                "r_o": {"linspace": [0.1, 0.5, 100]},
                "k1": {"linspace": [1, 9, 200]},
                "k2": {"linspace": [1, 9, 200]},
            },
            "MAX_GRID_RUNS",
        ),
        (
            {"r_o": [0.1], "p1": {"linspace": [1, 9, 2000]}, "p2": {"linspace": [1, 9, 2000]}},
            "MAX_GRID_RUNS",
        ),
        ({"r_o": [10**400], "k1": [1], "k2": [1]}, "positive and finite"),
        ({"r_o": {"linspace": [10**400, 1, 3]}, "k1": [1], "k2": [1]}, "too large"),
    ],
)
def test_a_grid_of_absurd_size_is_refused_naming_the_limit(table, match):
    with pytest.raises(ConfigError, match=match):
        grid_from_dict(table, name="huge")


def test_the_limits_leave_room_for_real_grids():
    assert len(BUILTIN["paper"]) < MAX_GRID_RUNS and len(PAPER_GAINS) < MAX_AXIS_VALUES


@settings(max_examples=300, deadline=None)
@given(toml_table("grid", list(_GRID_KEYS)))
def test_random_grid_toml_gives_a_grid_or_one_config_error(text: str):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "g.toml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            grid = load_grid(str(path))
        except ConfigError as exc:
            assert "\n" not in str(exc)
        else:
            assert 1 <= len(grid) <= MAX_GRID_RUNS


@settings(max_examples=150, deadline=None)
@given(st.text(max_size=200))
def test_random_text_as_a_grid_file_never_gives_a_traceback(text: str):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "g.toml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        with contextlib.suppress(ConfigError):
            load_grid(str(path))
