"""A run's inputs on its way to the engine: checked once where they enter, its obstacles built
once with its radius and handed to everything that reads them, its run id computed once.

Spies count the calls (``Simulator.check``, ``Simulator.obstacles``, ``run_id``) and keep the
obstacles each consumer receives; the runs are short (0.3 s of simulated time).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cbfsweep.core import compiled, simulate
from cbfsweep.core.config import RunSpec, Scenario, run_id
from cbfsweep.core.simulate import Simulator
from cbfsweep.pipeline import sweep
from cbfsweep.pipeline.sweep import Execution, evaluate
from cbfsweep.results.store import Store

SHORT = Scenario(t_end=0.3, t_move=0.25)
SPEC = RunSpec(0.2, 10.0, 10.0)


def _spy(monkeypatch: pytest.MonkeyPatch, owner: Any, name: str, seen: list[Any],
         keep: Callable[..., Any]) -> None:  # fmt: skip
    """Replace ``owner.name`` by a wrapper that appends ``keep(*args, **kwargs)`` to ``seen``."""
    original = getattr(owner, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        seen.append(keep(*args, **kwargs))
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, name, wrapper)


def test_a_sweep_checks_the_start_pose_once_per_radius_and_ids_each_run_once(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    checked: list[float] = []
    planned: list[RunSpec] = []
    simulated_ids: list[RunSpec] = []
    _spy(monkeypatch, Simulator, "check", checked, lambda self, spec, obstacles=None: spec.r_o)
    _spy(monkeypatch, sweep, "run_id", planned, lambda scenario, spec, solver: spec)
    _spy(monkeypatch, simulate, "run_id", simulated_ids, lambda scenario, spec, solver: spec)
    specs = [RunSpec(r_o, k1, 5.0) for r_o in (0.2, 0.1) for k1 in (5.0, 10.0)]
    with Store.create_or_open(tmp_path / "once.sqlite") as store:
        rows = evaluate(store, SHORT, [*specs, specs[0]], execution=Execution(jobs=1))
    assert checked == [0.1, 0.2]  # once per distinct radius, where the plan is made
    assert planned == [*specs, specs[0]] and simulated_ids == []  # the ids: once, in the plan
    assert [row["run_id"] for row in rows[:-1]] == [run_id(SHORT, s, "closed-form") for s in specs]
    assert all(row["status"] != "failed" for row in rows)


@pytest.mark.parametrize("engine", ["kernel", "reference"])
def test_the_obstacles_of_a_run_are_built_once_with_its_radius_and_handed_on(
    monkeypatch: pytest.MonkeyPatch, engine: str
) -> None:
    """The engine, the metrics and the mesh clearance receive the very list built for the run,
    whose obstacle 0 has the run's r_o, and the filter's pair radii are those of r_o."""
    sim = Simulator(SHORT, engine=engine)
    if engine == "kernel":
        compiled.load_kernel(sim, SPEC)  # its warm-up step builds obstacles of its own, once
    built: list[Any] = []
    handed: dict[str, list[Any]] = {"check": [], "mesh": [], "metrics": [], "engine": []}
    original_obstacles = Simulator.obstacles

    def obstacles(self: Simulator, r_o: float) -> Any:
        built.append(original_obstacles(self, r_o))
        return built[-1]

    monkeypatch.setattr(Simulator, "obstacles", obstacles)
    _spy(monkeypatch, Simulator, "check", handed["check"], lambda self, spec, obs=None: obs)
    _spy(monkeypatch, Simulator, "mesh_clearance", handed["mesh"], lambda self, qs, t, obs: obs)
    if engine == "kernel":
        _spy(monkeypatch, compiled, "run_inputs", handed["engine"], lambda sim, spec, obs: obs)
        _spy(monkeypatch, compiled, "run_result", handed["metrics"], lambda *a, **k: a[3])
        kept: list[Any] = []
        _spy(monkeypatch, compiled, "filtered_run", kept, lambda *args: args[2])
    else:
        _spy(monkeypatch, simulate, "reference_run", handed["engine"], lambda p, obs, *a, **k: obs)
        _spy(monkeypatch, Simulator, "_metrics", handed["metrics"], lambda self, obs, *a: obs)
    result = sim.run(SPEC)  # checked once (a run without a plan), then simulated
    assert not result.metrics.diverged and np.isfinite(result.metrics.min_clearance_mesh)
    (run_obstacles,) = built
    assert run_obstacles[0].radius == SPEC.r_o
    for consumer, received in handed.items():
        assert len(received) == 1 and received[0] is run_obstacles, consumer
    r_m2, _ = sim.plant.pair_radii(run_obstacles)
    r_m = SHORT.r_ee + SPEC.r_o + SHORT.r_pad  # the end-effector sphere against obstacle 0
    assert np.sqrt(r_m2[0]) == pytest.approx(r_m, rel=1e-15)
    if engine == "kernel":
        (scene,) = kept
        np.testing.assert_array_equal(scene.r_m2, r_m2)


def test_planned_runs_are_not_checked_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """``run_planned`` trusts the plan: no start-pose check, the planned id kept as given."""
    sim = Simulator(SHORT)
    checked: list[Any] = []
    _spy(monkeypatch, Simulator, "check", checked, lambda self, spec, obstacles=None: spec)
    (result,) = sim.run_planned([("planned-id", SPEC)])
    assert checked == [] and result.run_id == "planned-id"
