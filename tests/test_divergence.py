"""A run that blew up is ``diverged``, whether or not its state overflowed before the end."""

from __future__ import annotations

import math

import pytest

from cbfsweep.core.config import RunSpec, Scenario, scenario_hash
from cbfsweep.core.metrics import DIVERGED_VELOCITY_RATIO, diverged
from cbfsweep.core.simulate import Simulator
from cbfsweep.results.records import RunRecord


def test_a_run_that_blew_up_but_stayed_finite_is_diverged(robot) -> None:
    """κd·dt just past 2: the 1 ms Euler step of the PD loop is unstable, the velocities grow
    to 2e3 times their limits by t_end without overflowing. It is not a collision."""
    scenario = Scenario(kd=2000.55)  # 1/s
    result = Simulator(scenario, "auto", robot).run(RunSpec(0.2, 10.0, 10.0))
    m = result.metrics
    assert m.finite  # the state never overflowed ...
    assert m.max_velocity_ratio > 2 * DIVERGED_VELOCITY_RATIO  # ... but it blew up
    assert m.collided  # the arm went through the obstacle on the way
    assert m.outcome == "diverged"
    assert not m.good_run
    assert math.isnan(m.min_clearance_mesh)  # not measured on a blown-up path
    record = RunRecord.from_result(result, scenario_hash(scenario))
    assert record.status == "diverged"
    assert record.error is not None and "velocity limits" in record.error


def test_the_fastest_paper_runs_are_far_below_the_bound(simulator: Simulator) -> None:
    """The elbow passes its limit during avoidance (about 2.3 times): still a good run."""
    m = simulator.run(RunSpec(0.6, 100.0, 100.0)).metrics
    assert 1.0 < m.max_velocity_ratio < DIVERGED_VELOCITY_RATIO / 10
    assert not m.diverged


@pytest.mark.parametrize(
    ("finite", "ratio", "expected"),
    [
        (False, 1.0, True),
        (True, 1.0, False),
        (True, DIVERGED_VELOCITY_RATIO, False),
        (True, math.nextafter(DIVERGED_VELOCITY_RATIO, math.inf), True),
        (True, 1e276, True),
        (True, math.inf, False),  # a joint whose URDF limit is 0
        (True, math.nan, False),
    ],
)
def test_divergence_rule(finite: bool, ratio: float, expected: bool) -> None:
    assert diverged(finite, ratio) is expected
