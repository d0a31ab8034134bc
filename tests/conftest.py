"""Shared fixtures: one robot and one simulator of the default scenario per test session."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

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
    from cbfsweep.pipeline.sweep import run_sweep
    from cbfsweep.results.store import Store

    path = tmp_path_factory.mktemp("smoke") / "smoke.sqlite"
    with Store.create_or_open(path) as store:
        summary = run_sweep(store, load_grid("smoke"), Scenario(), jobs=2)
    assert summary.as_dict()["failed"] == 0
    return path
