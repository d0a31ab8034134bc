"""One run's parameters (:class:`RunSpec`) and the ids of scenarios and runs
(:func:`scenario_hash`, :func:`run_id`, :data:`SIMULATION_VERSION`, and :func:`run_stamp`, what
a worker compares to tell that it computes the run ids of the plan it was given). Every name is
importable from :mod:`cbfsweep.core.config`.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass

from .scenario import Scenario
from .scenario_parts import _finite


@dataclass(frozen=True)
class RunSpec:
    """The three swept parameters of one run.

    Attributes:
        r_o: Obstacle radius [m], positive.
        k1: ECBF gain on h [1/s²], positive.
        k2: ECBF gain on ḣ [1/s], positive.
    """

    r_o: float
    k1: float
    k2: float

    def __post_init__(self) -> None:
        _finite("r_o", self.r_o, positive=True, unit="m")
        _finite("k1", self.k1, positive=True)
        _finite("k2", self.k2, positive=True)
        object.__setattr__(self, "r_o", float(self.r_o))
        object.__setattr__(self, "k1", float(self.k1))
        object.__setattr__(self, "k2", float(self.k2))

    @property
    def real_poles(self) -> bool:
        """True when s² + k2·s + k1 has real roots (k2² ≥ 4·k1)."""
        return self.k2 * self.k2 >= 4.0 * self.k1


def scenario_hash(scenario: Scenario) -> str:
    """Stable short hash of a scenario's content."""
    payload = json.dumps(scenario.identity(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


#: Version of what a run computes. Bump it with any change that alters a run's numbers (even in
#: the last digit): it is part of every run_id, so a database resumed after such a change
#: simulates the runs anew instead of mixing results of two versions of the simulator.
#: 3: the loop calls the barrier and filter objects (several bodies and obstacles); the paper
#: scenario's metrics moved by at most 1.2e-14 relative (rounding of A = S J M⁻¹), every
#: outcome of the 1764-run paper sweep is unchanged (docs/performance.md).
#: 4: the lockstep loop (core/lockstep.py): the plant's q̈ is a_ref − M⁻¹ τ_qp (computed torque
#: cancels the dynamics exactly) and τ, G come from RNEA after the loop; trajectories move at
#: the rounding level (docs/performance.md gives the full-sweep comparison).
#: 5: the filter's rows A = 2 dᵀ J M⁻¹, the closed form and M⁻¹ τ_qp run across the woken runs
#: of a step with sums in a fixed order instead of BLAS dot products (rounding level).
#: 6: min_clearance_mesh is the minimum over every step, not over the logged samples (up to
#: 1.7 mm lower at r_o = 0.6 m); a run whose joints pass 500 times their velocity limits is
#: ``diverged`` even if its state stayed finite (core/metrics.py, ``diverged``).
#: 7: the compiled kernel (core/kernel) simulates every run it covers: its own CRBA, RNEA,
#: Cholesky and sums in a fixed order instead of Pinocchio's and numpy's (rounding level;
#: docs/performance.md gives the full-sweep comparison).
SIMULATION_VERSION = 7


def run_id(scenario: Scenario, spec: RunSpec, solver: str) -> str:
    """Content-derived id of a run: the same scenario, solver, parameters and
    :data:`SIMULATION_VERSION` give the same id."""
    payload = json.dumps(
        {
            "simulation_version": SIMULATION_VERSION,
            "scenario": scenario.identity(),
            "solver": solver,
            "r_o": repr(spec.r_o),
            "k1": repr(spec.k1),
            "k2": repr(spec.k2),
        },
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:24]


@functools.lru_cache(maxsize=8)
def run_stamp(scenario: Scenario, solver: str) -> str:
    """What the run ids of (scenario, solver) depend on besides the run's own numbers: a
    short hash of :data:`SIMULATION_VERSION`, the scenario's identity and the solver, and of
    :func:`run_id`'s formula (the id of one fixed run). A sweep's parent sends its stamp with
    every task; a worker of another cbfsweep or ``SIMULATION_VERSION`` computes another, and
    its runs become ``failed`` records instead of rows under a wrong id. Computed once per
    (scenario, solver) in a process."""
    probe = run_id(scenario, RunSpec(1.0, 1.0, 1.0), solver)
    payload = json.dumps([SIMULATION_VERSION, scenario_hash(scenario), solver, probe])
    return hashlib.sha256(payload.encode()).hexdigest()[:16]
