"""Configuration: validation when built, TOML overrides, content-derived run ids."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cbfsweep.core.config import RunSpec, Scenario, load_scenario, run_id
from cbfsweep.exceptions import ConfigError


@pytest.mark.parametrize(
    ("r_o", "k1", "k2", "match"),
    [
        (0.0, 1, 1, "r_o .* must be positive"),
        (-0.1, 1, 1, "r_o .* must be positive"),
        (0.2, math.nan, 1, "k1 must be a finite number"),
        (0.2, 1, math.inf, "k2 must be a finite number"),
        (0.2, -1, 1, "k1 must be positive"),
    ],
)
def test_bad_run_parameters_are_refused(r_o, k1, k2, match):
    with pytest.raises(ConfigError, match=match):
        RunSpec(r_o, k1, k2)


def test_toml_overrides_only_what_it_names(tmp_path: Path):
    path = tmp_path / "s.toml"
    path.write_text("[scenario]\nkp = 64\nwrist_lock = false\nq0 = [0, -0.2, 0.2, 0, 1.5, 0]\n")
    sc = load_scenario(path)
    assert sc.kp == 64.0 and isinstance(sc.kp, float)
    assert sc.wrist_lock is False
    assert sc.q0 == (0.0, -0.2, 0.2, 0.0, 1.5, 0.0)
    assert sc.kd == Scenario().kd


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[scenario\nkp = 1", "malformed TOML"),
        ("[scenario]\nkpp = 1", "unknown scenario key.*kpp.*available"),
        ("[scenario]\nkp = 'high'", "kp must be a number"),
        ("[scenario]\nkp = -5", "kp must be positive"),
        ("[scenario]\nwrist_lock = 1", "wrist_lock must be true or false"),
        ("[scenario]\nintegrator = 'euler'", "integrator must be one of"),
        ("[scenario]\nt_end = 5.0", "t_end .* must be at least t_move"),
        ("[scenario]\nlog_dt = 0.0015", "multiple of dt"),
        ("[scenaro]\nkp = 1", "unknown table"),
    ],
)
def test_bad_toml_gives_one_clear_error(tmp_path: Path, text: str, match: str):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_scenario(path)


def test_missing_toml_file():
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario("/nonexistent/scenario.toml")


def test_run_id_depends_on_content_only():
    sc = Scenario()
    a = run_id(sc, RunSpec(0.2, 10, 10), "closed-form")
    assert a == run_id(Scenario(), RunSpec(0.2, 10.0, 10.0), "closed-form")
    assert a != run_id(sc, RunSpec(0.2, 10, 10.000001), "closed-form")
    assert a != run_id(sc, RunSpec(0.2, 10, 10), "clarabel")
    assert a != run_id(sc.replace(kp=99.0), RunSpec(0.2, 10, 10), "closed-form")


def test_scenario_is_frozen():
    with pytest.raises(AttributeError):
        Scenario().kp = 5.0  # type: ignore[misc]


# --- scenarios of absurd size, and random TOML never a traceback -----------------------------

import dataclasses  # noqa: E402
import tempfile  # noqa: E402

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from toml_strategies import VALUES, toml_table  # noqa: E402

from cbfsweep.core.config import MAX_RUN_BYTES, run_memory_bytes, scenario_from_dict  # noqa: E402

FIELDS = [f.name for f in dataclasses.fields(Scenario)]


def test_a_scenario_of_no_step_is_refused():
    with pytest.raises(ConfigError, match="gives 0 control steps; a run needs at least 1"):
        Scenario(t_move=1e-6, t_end=1e-6)


@pytest.mark.parametrize("changes", [{"t_end": 1e7}, {"dt": 1e-300}, {"t_end": 1e308, "t_move": 1}])
def test_a_scenario_too_large_to_simulate_is_refused_naming_the_limit(changes):
    with pytest.raises(ConfigError, match=r"the limit is 1 GiB \(config.MAX_RUN_BYTES\)"):
        Scenario(**changes)


def test_the_memory_estimate_covers_what_the_simulator_allocates(simulator):
    """Simulator.run's arrays of the default scenario, counted from the objects it holds."""
    sc = simulator.scenario
    nv = simulator.robot.nv
    steps = sc.steps
    reference = sum(a.nbytes for a in simulator.reference)
    logged = 8 * steps * (3 + 5 * nv + 1) + steps  # P, V, Q, TAU, TAU_QP, GRAV, H, STATUS
    feedforward = 8 * steps * nv
    allocated = reference + simulator.desired_path.nbytes + logged + feedforward
    assert allocated <= run_memory_bytes(steps, nv) <= 1.1 * allocated


@settings(max_examples=200, deadline=None)
@given(
    t_end=st.floats(min_value=1e-9, max_value=1e12),
    dt=st.floats(min_value=1e-12, max_value=0.02),
)
def test_an_accepted_scenario_has_a_step_and_fits_the_memory_limit(t_end: float, dt: float):
    try:
        sc = Scenario(t_move=t_end, t_end=t_end, dt=dt, log_dt=dt)
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    assert sc.steps >= 1
    assert run_memory_bytes(sc.steps, len(sc.q0)) <= MAX_RUN_BYTES


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from([*FIELDS, "nope"]), VALUES, max_size=6))
def test_random_scenario_values_give_a_scenario_or_a_config_error(values):
    try:
        scenario_from_dict(values)
    except ConfigError as exc:
        assert "\n" not in str(exc)


def _load_text(text: str) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "s.toml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            load_scenario(path)
        except ConfigError as exc:
            assert "\n" not in str(exc).strip() or "malformed TOML" in str(exc)


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
@settings(max_examples=300, deadline=None)
@given(toml_table("scenario", FIELDS))
def test_random_scenario_toml_never_gives_a_traceback(text: str):
    _load_text(text)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_random_text_as_a_scenario_file_never_gives_a_traceback(text: str):
    _load_text("[scenario]\n" + text)
    _load_text(text)


def test_a_toml_path_that_is_not_a_small_regular_file_is_refused(tmp_path: Path):
    with pytest.raises(ConfigError, match="not a regular file"):
        load_scenario("/dev/zero")  # reading it would never end
    with pytest.raises(ConfigError, match="not a regular file"):
        load_scenario(tmp_path)
    big = tmp_path / "big.toml"
    big.write_text("[scenario]\n" + "# padding\n" * 200_000)
    with pytest.raises(ConfigError, match="MAX_TOML_BYTES"):
        load_scenario(big)
    deep = tmp_path / "deep.toml"
    deep.write_text("[scenario]\nq0 = " + "[" * 50_000 + "]" * 50_000 + "\n")
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_scenario(deep)
