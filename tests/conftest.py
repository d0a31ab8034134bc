"""Shared fixtures: one robot and one simulator of the default scenario per test session."""

from __future__ import annotations

import inspect
import os
import types
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

# A pytest-xdist worker (make check) inherits COLUMNS=80 and LINES=24 from execnet; rich would
# fix its consoles at 80 columns when cbfsweep.cli is imported, and the tests that read whole
# tables (COLUMNS=250 given to the runner) would see them squeezed.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.pop("COLUMNS", None)
    os.environ.pop("LINES", None)

from cbfsweep.core.config import Scenario
from cbfsweep.core.robot import Robot
from cbfsweep.core.simulate import Simulator


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    return Scenario()


@pytest.fixture(scope="session")
def robot(scenario: Scenario) -> Robot:
    return Robot(scenario)


@pytest.fixture(scope="session")
def simulator(scenario: Scenario, robot: Robot) -> Simulator:
    return Simulator(scenario, "auto", robot)


@pytest.fixture()
def rng() -> np.random.Generator:
    return np.random.default_rng(20231213)


@pytest.fixture(scope="session")
def smoke_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke grid (2 radii × 3 × 3 gains: collisions, stalls, good runs), swept once.

    Shared by the tests of the session: copy it before changing it.
    """
    from cbfsweep.pipeline.grids import load_grid
    from cbfsweep.pipeline.sweep import Execution, run_sweep
    from cbfsweep.results.store import Store

    path = tmp_path_factory.mktemp("smoke") / "smoke.sqlite"
    with Store.create_or_open(path) as store:
        summary = run_sweep(store, load_grid("smoke"), Scenario(), execution=Execution(jobs=2))
    assert summary.as_dict()["failed"] == 0
    return path


#: Source text of a test, of a fixture it uses or of a helper of the tests they call that makes
#: the test ``slow`` at collection: it sweeps a grid, simulates whole runs, starts a Dask cluster
#: or runs a subprocess. ``make check`` runs the rest (``-m "not slow"``); ``make test`` all.
SLOW_SOURCE = (
    # sweeps and searches that simulate
    "run_sweep(",
    "sweep_grid(",
    "sweep_family(",
    '"run", "--grid"',
    '"build-dataset"',
    "refine_in_store(",
    '"--refine"',
    '"--simulate"',
    '"--simulate-cv"',
    # whole runs: a simulator's run or batch, the simulate command
    ".run(",
    "run_batch(",
    "run_planned(",
    "reference_run(",
    "simulate_one(",
    "simulate_batch(",
    '["simulate", ',
    # processes and clusters
    "subprocess.",
    "sys.executable",
    "LocalCluster",
    "dask scheduler",
)
#: Fixtures that sweep, by name (their source says so too; the name keeps the rule readable).
SLOW_FIXTURES = frozenset({"smoke_db"})
TESTS = Path(__file__).resolve().parent


def _code_names(code: types.CodeType) -> Iterator[str]:
    """The global names ``code`` and the functions defined inside it refer to."""
    yield from code.co_names
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            yield from _code_names(const)


def _is_slow_source(function: object, seen: dict[object, bool]) -> bool:
    """Whether ``function`` (a test, fixture or helper defined under tests/) or a helper of the
    tests it calls holds one of :data:`SLOW_SOURCE`."""
    function = inspect.unwrap(getattr(function, "__func__", function))  # type: ignore[arg-type]
    if function in seen:
        return seen[function]
    seen[function] = False
    if not isinstance(function, types.FunctionType):
        return False
    try:
        if not Path(inspect.getfile(function)).resolve().is_relative_to(TESTS):
            return False
        source = inspect.getsource(function)
    except (OSError, TypeError):
        return False
    slow = any(text in source for text in SLOW_SOURCE) or any(
        _is_slow_source(function.__globals__[name], seen)
        for name in set(_code_names(function.__code__))
        if isinstance(function.__globals__.get(name), types.FunctionType)
    )
    seen[function] = slow
    return slow


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark ``slow`` every test that sweeps, simulates whole runs, starts a cluster or a
    subprocess, or uses a fixture that does (the smoke database among them), on top of the
    tests marked by hand."""
    seen: dict[object, bool] = {}
    for item in items:
        if not isinstance(item, pytest.Function) or item.get_closest_marker("slow"):
            continue
        fixtures = item._fixtureinfo.name2fixturedefs
        slow = bool(SLOW_FIXTURES & set(item.fixturenames)) or _is_slow_source(item.obj, seen)
        slow = slow or any(
            _is_slow_source(definition.func, seen)
            for name in item.fixturenames
            for definition in fixtures.get(name, ())
        )
        if slow:
            item.add_marker(pytest.mark.slow)
