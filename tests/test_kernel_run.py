"""The compiled filtered run (cbfsweep.core.kernel.run) against the reference loop, run by run.

``Simulator(..., engine="reference").run`` (Pinocchio, numpy, the closed-form filter and daqp)
is the reference; ``simulate_compiled`` runs the same simulator's run on the kernel, which is
what ``Simulator.run`` does by default. The
kernel computes M⁻¹ by Cholesky where Pinocchio has its own algorithm, τ_nom = M a_ref + C v + G
where the simulator calls RNEA, solves multi-row QPs by its own active-set
method where the simulator calls daqp (3.9e-12 apart, tests/test_kernel_filter.py) and sums
the metrics in step order where numpy sums pairwise: so the runs agree to rounding, not to the
bit. Every metric is held to 1e-9 relative (with a floor of 1e-12 in its own unit for the
metrics that are rounding themselves, like the end error of 1.7e-13 m), every logged q to
1e-9 rad, and the outcome must be the same.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from same_run import RTOL, assert_same_run

from cbfsweep.core.compiled import run_inputs, run_result, simulate_compiled
from cbfsweep.core.config import ObstacleSpec, RunSpec, Scenario, run_id
from cbfsweep.core.kernel import chain_model
from cbfsweep.core.kernel.filter import ACTIVE, FAILED
from cbfsweep.core.kernel.run import filtered_run
from cbfsweep.core.metrics import RunResult
from cbfsweep.core.simulate import Simulator
from cbfsweep.exceptions import SolverError

#: The first run on a machine compiles the kernel (about a minute); later runs load the cache.
pytestmark = pytest.mark.slow

PAPER_CELLS = json.loads(Path("/work/shared/paper_cells.json").read_text())["runs"]


def _kernel(sim: Simulator, spec: RunSpec) -> RunResult:
    """``spec`` on the kernel as ``Simulator.run`` runs it: its run id, its obstacles built once."""
    rid = run_id(sim.scenario, spec, sim.solver)
    return simulate_compiled(sim, rid, spec, sim.obstacles(spec.r_o))


@pytest.fixture(scope="module")
def paper() -> Simulator:
    return Simulator(Scenario(), engine="reference")


@pytest.mark.parametrize("cell", PAPER_CELLS, ids=lambda c: f"{c['r_o']}-{c['k1']}-{c['k2']}")
def test_the_paper_cells_match_the_simulator(paper: Simulator, cell: dict[str, object]) -> None:
    spec = RunSpec(float(cell["r_o"]), float(cell["k1"]), float(cell["k2"]))  # type: ignore[arg-type]
    kernel = _kernel(paper, spec)
    assert_same_run(kernel, paper.run(spec))
    assert kernel.metrics.outcome == cell["outcome"]
    for name in ("min_clearance", "min_h", "ctrl_effort", "track_sep", "qp_active_fraction"):
        assert getattr(kernel.metrics, name) == pytest.approx(cell[name], rel=RTOL), name
    # the filter really acted: the wrists (locked) got no τ_qp, the arm joints did
    tau_qp = kernel.trajectory[:, 1 + 3 * 6 : 1 + 4 * 6]
    assert np.abs(tau_qp[:, 3:]).max() == 0.0 and np.abs(tau_qp[:, :3]).max() > 1.0


@pytest.mark.parametrize(
    ("spec", "outcome"),
    [(RunSpec(0.2, 1.0, 1.0), "collided"), (RunSpec(0.2, 10.0, 100.0), "stalled")],
    ids=["collided", "stalled"],
)
def test_a_collided_and_a_stalled_run_match_the_simulator(
    paper: Simulator, spec: RunSpec, outcome: str
) -> None:
    kernel = _kernel(paper, spec)
    assert kernel.metrics.outcome == outcome
    assert_same_run(kernel, paper.run(spec))


def test_a_whole_arm_run_matches_the_simulator() -> None:
    """bodies = "arm" (every sphere against the obstacle, multi-row QPs on the active-set
    path): the paper's sweep at r_o = 0.6 m, a good run, and the same sweep in 3 s, in which
    the arm's spheres collide."""
    spec = RunSpec(0.6, 15.0, 5.0)
    for scenario, outcome in [
        (Scenario(bodies="arm"), "good"),
        (Scenario(bodies="arm", t_end=3.0, t_move=3.0), "collided"),
    ]:
        sim = Simulator(scenario, engine="reference")
        kernel = _kernel(sim, spec)
        reference = sim.run(spec)
        assert len(sim.bodies) > 3 and reference.metrics.qp_active_fraction > 0.05
        assert kernel.metrics.outcome == outcome
        assert_same_run(kernel, reference)
    run = run_inputs(sim, spec, sim.obstacles(spec.r_o))
    filtered_run(*run)
    # some steps had more than one violated row (the active-set path), and none failed
    rows = run.out.H.shape[0]
    assert (run.out.STATUS == ACTIVE).sum() > 0.05 * rows and not (run.out.STATUS == FAILED).any()


def test_a_moving_obstacle_run_matches_the_simulator() -> None:
    """An obstacle crossing the path while the arm passes, and a second one, fixed."""
    crossing = Scenario(
        t_end=4.0,
        t_move=3.0,
        obstacles=(
            ObstacleSpec(phase=0.5, offset=(0.0, 0.4, 0.0), velocity=(0.0, -0.1, 0.0)),
            ObstacleSpec(radius=0.1, phase=0.8, offset=(0.0, 0.0, 0.25)),
        ),
    )
    sim = Simulator(crossing, engine="reference")
    spec = RunSpec(0.15, 10.0, 10.0)
    kernel = _kernel(sim, spec)
    reference = sim.run(spec)
    assert reference.metrics.qp_active_fraction > 0.0
    assert_same_run(kernel, reference)


def test_an_rk4_run_matches_the_simulator() -> None:
    """RK4 of the plant (four forward dynamics per step, Cholesky here, ABA there)."""
    sim = Simulator(Scenario(integrator="rk4", t_end=3.0, t_move=3.0), engine="reference")
    spec = RunSpec(0.2, 10.0, 10.0)
    reference = sim.run(spec)
    assert reference.metrics.qp_active_fraction > 0.05
    assert_same_run(_kernel(sim, spec), reference)


def test_a_plant_of_its_own_gives_the_same_run(paper: Simulator) -> None:
    """With ``own_plant`` the plant's q̈ = M_p⁻¹(τ − C_p v − G_p) from a second ChainModel
    (the same robot): the shortcut q̈ = a_ref − M⁻¹ τ_qp up to rounding."""
    spec = RunSpec(0.2, 10.0, 10.0)
    obstacles = paper.obstacles(spec.r_o)
    run = run_inputs(paper, spec, obstacles)
    run = run._replace(
        plant=chain_model(paper.robot.model), scene=run.scene._replace(own_plant=True)
    )
    done = filtered_run(*run)
    assert_same_run(
        run_result(
            paper, run_id(paper.scenario, spec, paper.solver), spec, obstacles, run.out, done, 0.0
        ),
        paper.run(spec),
    )


def test_other_solver_paths_are_refused() -> None:
    sim = Simulator(Scenario(), solver="clarabel")
    with pytest.raises(SolverError, match="does not cover this scenario: solver 'clarabel'"):
        run_inputs(sim, RunSpec(0.2, 10.0, 10.0), sim.obstacles(0.2))


@pytest.mark.parametrize(
    ("scenario", "solver", "engine"),
    [
        (Scenario(), "auto", "kernel"),
        (Scenario(bodies="arm"), "closed-form", "kernel"),
        (Scenario(), "clarabel", "reference"),
        (Scenario(torque_limits=True), "auto", "reference"),
    ],
    ids=["paper", "whole-arm", "clarabel", "torque-limits"],
)
def test_the_engine_is_the_kernel_wherever_it_covers_the_scenario(
    scenario: Scenario, solver: str, engine: str
) -> None:
    sim = Simulator(scenario, solver)
    assert sim.engine == engine
    assert (sim.kernel_models.refusal is None) == (engine == "kernel")
    if engine == "reference":
        with pytest.raises(SolverError, match="does not cover"):
            _ = Simulator(scenario, solver, engine="kernel").engine
    assert Simulator(scenario, solver, engine="reference").engine == "reference"


def test_the_default_engine_is_the_kernel_and_agrees_with_the_reference(paper: Simulator) -> None:
    """``Simulator.run`` on the default engine gives the kernel's run (the same bits as
    ``simulate_compiled``) and says so; the reference loop's run agrees with it."""
    spec = RunSpec(0.3, 20.0, 15.0)
    default = Simulator(Scenario()).run(spec)
    assert default.engine == "kernel" and paper.run(spec).engine == "reference"
    compiled = _kernel(paper, spec)
    assert np.array_equal(default.trajectory, compiled.trajectory)
    assert_same_run(default, paper.run(spec))
