"""Grids: the builtin sizes, TOML forms (lists, ranges, poles) and their validation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from cbfsweep.core.config import Scenario, load_scenario, run_id, scenario_hash
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.grids import (
    BUILTIN,
    PAPER_GAINS,
    PAPER_RADII,
    Grid,
    feature_names,
    grid_from_dict,
    grid_from_file,
    load_grid,
    pole_pairs,
    scenario_points,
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


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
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


# --- scenario axes ([grid.scenario]) -------------------------------------------------------

_FAMILY = {
    "r_o": [0.2],
    "k1": [1, 10],
    "k2": [10],
    "scenario": {"obstacle_phase": [0.3, 0.5, 0.7], "t_move": {"linspace": [7, 10, 2]}},
}


def test_scenario_axes_cross_in_order_last_axis_fastest():
    grid = grid_from_dict(_FAMILY, name="fam")
    assert feature_names(grid) == ("obstacle_phase", "t_move")
    assert grid.n_points == 6 and len(grid) == 2 and grid.total_runs == 12
    points = scenario_points(grid, Scenario())
    assert [tuple(p.features.values()) for p in points] == [
        (phase, t) for phase in (0.3, 0.5, 0.7) for t in (7.0, 10.0)
    ]
    for point in points:
        assert point.scenario.obstacle_phase == point.features["obstacle_phase"]
        assert point.scenario.t_move == point.features["t_move"]
        assert point.scenario.t_end == 12.0  # the base's, untouched
    # the default point is the default scenario itself: same hash, so paper runs are reused
    assert scenario_hash(points[3].scenario) == scenario_hash(Scenario())
    assert len({scenario_hash(p.scenario) for p in points}) == 6


def test_a_grid_without_axes_has_one_point_without_features():
    grid = BUILTIN["smoke"]
    assert feature_names(grid) == () and grid.n_points == 1 and grid.total_runs == 18
    base = Scenario(t_end=14.0)
    [point] = scenario_points(grid, base)
    assert point.scenario == base and point.features == {}
    assert "scenario_axes" not in grid.as_dict()  # older sweeps' grid_json unchanged


def test_scenario_axes_are_part_of_the_grid_json():
    stored = json.loads(grid_from_dict(_FAMILY, name="fam").to_json())
    assert stored["scenario_axes"] == [
        {"field": "obstacle_phase", "values": [0.3, 0.5, 0.7]},
        {"field": "t_move", "values": [7.0, 10.0]},
    ]
    assert stored["scenario_zip"] == []


def test_zip_moves_axes_together_and_crosses_the_rest():
    table = {
        **_FAMILY,
        "scenario": {
            "t_move": [7, 10, 14],
            "obstacle_phase": [0.3, 0.7],
            "t_end": [9, 12, 16],
            "zip": [["t_move", "t_end"]],
        },
    }
    grid = grid_from_dict(table, name="zip")
    assert feature_names(grid) == ("t_move", "obstacle_phase", "t_end")
    points = scenario_points(grid, Scenario())
    assert [(p.scenario.t_move, p.scenario.obstacle_phase, p.scenario.t_end) for p in points] == [
        (7.0, 0.3, 9.0),
        (7.0, 0.7, 9.0),
        (10.0, 0.3, 12.0),
        (10.0, 0.7, 12.0),
        (14.0, 0.3, 16.0),
        (14.0, 0.7, 16.0),
    ]


def test_obstacle_vector_axes_give_one_feature_per_component():
    base = load_scenario(Path(__file__).parents[1] / "docs" / "grids" / "three_obstacles.toml")
    table = {
        "r_o": [0.2],
        "k1": [10],
        "k2": [10],
        "scenario": {
            "obstacles": [
                {"obstacle": 2, "velocity": [[0, 0.1, 0], [0, 0.3, 0]]},
                {"obstacle": 1, "offset": {"linspace": [[0, 0, 0.2], [0, 0, 0.4], 3]}},
            ]
        },
    }
    grid = grid_from_dict(table, name="moving")
    assert feature_names(grid) == (
        "obstacle2_velocity_x",
        "obstacle2_velocity_y",
        "obstacle2_velocity_z",
        "obstacle1_offset_x",
        "obstacle1_offset_y",
        "obstacle1_offset_z",
    )
    points = scenario_points(grid, base)
    assert len(points) == 6
    last = points[-1]
    assert last.scenario.obstacles[2].velocity == (0.0, 0.3, 0.0)
    assert last.scenario.obstacles[1].offset == (0.0, 0.0, 0.4)
    assert last.scenario.obstacles[1].radius == base.obstacles[1].radius  # the rest kept
    assert last.features["obstacle1_offset_z"] == 0.4
    assert last.features["obstacle2_velocity_y"] == 0.3


def test_obstacle_0_of_the_default_scenario_keeps_its_form():
    table = {**_FAMILY, "scenario": {"obstacles": [{"offset": [[0, 0, 0], [0, 0, 0.1]]}]}}
    points = scenario_points(grid_from_dict(table, name="o"), Scenario())
    assert scenario_hash(points[0].scenario) == scenario_hash(Scenario())
    assert points[1].scenario.obstacle_offset == (0.0, 0.0, 0.1)
    moving = {**_FAMILY, "scenario": {"obstacles": [{"velocity": [[0, 0.2, 0]]}]}}
    [point] = scenario_points(grid_from_dict(moving, name="m"), Scenario())
    assert point.scenario.obstacle_specs()[0].velocity == (0.0, 0.2, 0.0)
    assert point.scenario.obstacle_specs()[0].phase == 0.5


@pytest.mark.parametrize(
    ("scenario", "match"),
    [
        ({"q0": [[0, 0, 0, 0, 0, 0]]}, "cannot sweep q0"),
        ({"integrator": ["rk4"]}, "cannot sweep integrator"),
        ({"t_move": []}, "at least one value"),
        ({"t_move": [7, 7]}, "more than once"),
        ({"t_move": [7, True]}, "must be numbers"),
        ({"t_move": ["7"]}, "must be numbers"),
        ({"t_move": 7}, "must be a list"),
        ({"t_move": {"linspace": [7, 10]}}, r"\[start, stop, n\]"),
        ({"obstacle_offset": [[0, 0]]}, r"vector \[x, y, z\]"),
        ({"obstacle_offset": [0, 0, 1]}, r"vector \[x, y, z\]"),
        ({"obstacle_offset": {"linspace": [[0, 0, 0], [1, 1, 1], 0]}}, "n an integer"),
        ({"obstacles": [{"spin": [1]}]}, "cannot sweep spin"),
        ({"obstacles": [{"obstacle": -1, "phase": [0.2]}]}, "an index"),
        ({"obstacles": {"phase": [0.2]}}, r"\[\[grid.scenario.obstacles\]\]"),
        ({"t_move": [7, 8], "zip": [["t_move", "t_end"]]}, "not an axis"),
        ({"t_move": [7, 8], "t_end": [9], "zip": [["t_move", "t_end"]]}, "same length"),
        ({"t_move": [7], "zip": "t_move"}, "list of lists"),
        ({"obstacle_phase": [0.2], "obstacles": [{"phase": [0.3]}]}, "twice"),
        ("t_move", r"\[grid.scenario\] must be a table"),
    ],
)
def test_bad_scenario_axes_are_one_config_error(scenario, match):
    with pytest.raises(ConfigError, match=match) as caught:
        grid_from_dict({**_FAMILY, "scenario": scenario}, name="bad", source="g.toml")
    assert "\n" not in str(caught.value) and str(caught.value).startswith("g.toml")


@pytest.mark.parametrize(
    ("scenario", "match"),
    [
        ({"t_move": [7, 14]}, r"t_move = 14.0.*t_end \(12.0 s\) must be at least t_move"),
        ({"obstacle_phase": [0.5, 1.5]}, r"obstacle_phase must be in \[0, 1\]"),
        ({"dt": [0.001, 0.5]}, "log_dt .* must be a multiple of dt"),
        ({"obstacles": [{"obstacle": 3, "phase": [0.2]}]}, "obstacle 3 is swept"),
        ({"obstacles": [{"radius": [0.2]}]}, "obstacle 0 is the swept one"),
    ],
)
def test_every_point_is_validated_as_a_scenario(scenario, match):
    grid = grid_from_dict({**_FAMILY, "scenario": scenario}, name="bad")
    with pytest.raises(ConfigError, match=match) as caught:
        scenario_points(grid, Scenario())
    assert "\n" not in str(caught.value)


def test_scenario_axes_count_towards_the_run_limit():
    table = {
        "r_o": {"linspace": [0.1, 0.5, 100]},
        "k1": {"linspace": [1, 100, 100]},
        "k2": [10],
        "scenario": {"t_move": {"linspace": [5, 10, 101]}},
    }
    with pytest.raises(ConfigError, match="MAX_GRID_RUNS"):
        grid_from_dict(table, name="huge")


def test_a_grid_file_with_scenario_axes_loads(tmp_path: Path):
    path = tmp_path / "family.toml"
    path.write_text(
        "[grid]\nr_o = [0.2]\nk1 = [10]\nk2 = [10]\n"
        "[grid.scenario]\nobstacle_phase = [0.3, 0.7]\n"
        "[[grid.scenario.obstacles]]\noffset = [[0, 0, 0], [0, 0.1, 0]]\n"
        "[scenario]\nt_end = 14.0\n",
        encoding="utf-8",
    )
    grid = load_grid(str(path))
    base = load_scenario(path)
    points = scenario_points(grid, base)
    assert [p.features["obstacle0_offset_y"] for p in points] == [0.0, 0.1, 0.0, 0.1]
    assert all(p.scenario.t_end == 14.0 for p in points)
