"""A falsifier: the plant in an uncertainty box that brings one gain pair closest to collision.

For fixed (r_o, κ1, κ2), :func:`falsify` searches the box [low, high] of every key of an
``[uncertainty]`` table (:class:`~cbfsweep.core.uncertainty.Uncertainty`; its coordinates,
``Uncertainty.parameters``: an integer key over its integers, each axis of a vector key on its
own; the base scenario's ``noise_seed`` stays) for the plant
(``[scenario.plant]``) that minimises the run's clearance: ``min_clearance`` (the end-effector
sphere), and the body spheres' ``min_clearance_arm`` too when the scenario protects the arm.
A run that diverges counts as :data:`DIVERGED_CLEARANCE` for the search, below any real
clearance; its reported clearance is NaN, and it collides only if its metrics say so.

The search is Optuna's ask/tell with a seeded sampler (``cmaes``, ``tpe`` or ``random``), in
``restarts`` rounds that split the budget, each a new study seeded from (seed, round): CMA-ES
restarted from a new random start rather than one that has converged. Every simulation is
an ordinary run of the database (its scenario is the base one with the proposed plant),
linked to one ``sweeps`` row named ``search:falsify`` (a search's, so no score, ranking or
training table counts its runs as grid runs): a rerun of the same call proposes the same
plants, finds their runs and simulates nothing. The worst case is a scenario, which
``scenario_toml`` writes as a file that ``cbfsweep simulate --scenario`` replays.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.cbf import AUTO, resolve_solver
from ..core.config import RunSpec, Scenario
from ..core.uncertainty import Uncertainty
from ..exceptions import CbfsweepError, ConfigError
from ..results.score import SEARCH_SWEEP_PREFIX
from ..results.store import Store
from .optuna_search import _require

logger = logging.getLogger(__name__)

STRATEGIES = ("cmaes", "tpe", "random")
#: The clearance a diverged (or failed) run counts as [m]: below any real one.
DIVERGED_CLEARANCE = -10.0


@dataclass(frozen=True)
class Trial:
    """One simulated plant.

    Attributes:
        values: Its values of the box's keys (an integer key's an int, a vector key's
            (x, y, z)). run_id, status: Its run and outcome.
        clearance: The run's clearance [m] (:func:`run_clearance`; NaN if it diverged).
        collided: Whether the run collided (``collided``, or ``collided_arm`` when the
            scenario protects the arm).
        objective: What the search minimised: ``clearance``, or :data:`DIVERGED_CLEARANCE`.
    """

    values: dict[str, Any]
    run_id: str
    status: str
    clearance: float
    collided: bool
    objective: float


@dataclass(frozen=True)
class FalsifyResult:
    """What :func:`falsify` found.

    Attributes:
        worst: The trial of the lowest clearance (the first such, in trial order).
        scenario: Its scenario (the base with the worst plant).
        trials: Every trial, in order (a repeated plant is one run, told again).
        simulations: Distinct runs the search used; new_runs: those simulated by this call.
        sweep_id: The ``falsify`` sweeps row.
    """

    worst: Trial
    scenario: Scenario
    trials: tuple[Trial, ...]
    simulations: int
    new_runs: int
    sweep_id: int

    @property
    def collided(self) -> bool:
        return self.worst.collided

    def _distinct(self) -> list[Trial]:
        """Each distinct run once, in the order the search first met it."""
        seen: dict[str, Trial] = {}
        for trial in self.trials:
            seen.setdefault(trial.run_id, trial)
        return list(seen.values())

    @property
    def collisions(self) -> int:
        """Distinct runs that collided (a diverged run counts if it collided first)."""
        return sum(trial.collided for trial in self._distinct())

    @property
    def divergences(self) -> int:
        """Distinct runs that diverged."""
        return sum(trial.status == "diverged" for trial in self._distinct())

    @property
    def first_collision(self) -> int | None:
        """The simulations spent when the first colliding run was found (1-based), or None."""
        for spent, trial in enumerate(self._distinct(), 1):
            if trial.collided:
                return spent
        return None

    @property
    def least_clearance(self) -> float:
        """The least clearance of a run that did not diverge [m] (NaN: every run diverged)."""
        finite = [t.clearance for t in self.trials if math.isfinite(t.clearance)]
        return min(finite) if finite else math.nan


def run_clearance(row: dict[str, Any], protects_arm: bool) -> float:
    """The clearance a stored run gave [m]: ``min_clearance``, and with ``protects_arm`` the
    lower ``min_clearance_arm``; NaN for a diverged run."""
    if row["status"] == "diverged":
        return math.nan
    values = [float(row["min_clearance"])]
    if protects_arm and row.get("min_clearance_arm") is not None:
        values.append(float(row["min_clearance_arm"]))
    finite = [v for v in values if math.isfinite(v)]
    return min(finite) if finite else math.nan


def _trial(values: dict[str, Any], row: dict[str, Any], protects_arm: bool) -> Trial:
    if row["status"] == "failed":
        raise CbfsweepError(f"falsify: the run of plant {values} failed: {row.get('error')}")
    clearance = run_clearance(row, protects_arm)
    collided = bool(row["collided"]) or (protects_arm and bool(row.get("collided_arm")))
    objective = clearance if math.isfinite(clearance) else DIVERGED_CLEARANCE
    return Trial(values, str(row["run_id"]), str(row["status"]), clearance, collided, objective)


def check_strategy(strategy: str) -> str:
    """``strategy`` if it is one of :data:`STRATEGIES`; else a :class:`ConfigError` naming them."""
    if strategy not in STRATEGIES:
        raise ConfigError(
            f"unknown {{strategy}} {strategy!r}; available: {', '.join(STRATEGIES)}",
            field="strategy",
            value=strategy,
        )
    return strategy


def _sampler(strategy: str, seed: int, round_: int) -> Any:
    """The sampler of round ``round_`` of a call with ``seed`` (a seed of its own for each
    (seed, round), so that rounds of two calls do not share one)."""
    seed = int(np.random.SeedSequence([seed, round_]).generate_state(1)[0])
    optuna = _require("optuna", strategy)
    if strategy == "cmaes":
        _require("cmaes", strategy)
        return optuna.samplers.CmaEsSampler(seed=seed)
    if strategy == "tpe":
        return optuna.samplers.TPESampler(seed=seed)
    return optuna.samplers.RandomSampler(seed=seed)


def _box(optuna: Any, uncertainty: Uncertainty) -> tuple[dict[str, Any], dict[str, float]]:
    """Optuna's distribution of each coordinate of the box that spans an interval (an
    ``IntDistribution`` for an integer key, a ``FloatDistribution`` per axis of a vector
    key), and the value of each coordinate that does not."""
    distributions: dict[str, Any] = {}
    fixed: dict[str, float] = {}
    for p in uncertainty.parameters:
        d = p.distribution
        if not d.high > d.low:
            fixed[p.name] = d.low
        elif d.integer:
            distributions[p.name] = optuna.distributions.IntDistribution(int(d.low), int(d.high))
        else:
            distributions[p.name] = optuna.distributions.FloatDistribution(d.low, d.high)
    return distributions, fixed


@dataclass(frozen=True)
class FalsifySettings:
    """How the falsifier searches: its trials, seed, strategy and rounds.

    Attributes:
        budget: Trials (proposals), ≥ 1; a proposal repeated is not simulated again.
        seed: Seed of the samplers (round r's from ``SeedSequence([seed, r])``).
        strategy: ``cmaes``, ``tpe`` or ``random`` (Optuna, the ``search`` extra).
        restarts: Rounds the budget is split into, ≥ 1.

    Raises:
        ConfigError: A bad budget, strategy or restarts.
    """

    budget: int
    seed: int = 0
    strategy: str = "cmaes"
    restarts: int = 2

    def __post_init__(self) -> None:
        check_strategy(self.strategy)
        if self.budget < 1 or self.restarts < 1:
            raise ConfigError(
                f"budget and restarts must be >= 1, got {self.budget} and {self.restarts}"
            )

    @property
    def rounds(self) -> list[int]:
        """The trials of each round: the budget split as evenly as it goes, earlier first."""
        budget, restarts = self.budget, self.restarts
        return [budget // restarts + (1 if r < budget % restarts else 0) for r in range(restarts)]


def falsify(
    store: Store,
    scenario: Scenario,
    spec: RunSpec,
    uncertainty: Uncertainty,
    settings: FalsifySettings,
    *,
    solver: str = AUTO,
) -> FalsifyResult:
    """Search ``uncertainty``'s box for the plant of least clearance for ``spec``.

    Args:
        store: An open results database; this process writes to it.
        scenario: The base scenario (its plant's other fields stay).
        spec: The radius and gains under test.
        uncertainty: The box (:class:`~cbfsweep.core.uncertainty.Uncertainty`).
        settings: The budget, seed, strategy and rounds of the search.
        solver: As for ``cbfsweep run``.

    Raises:
        ConfigError: A plant of the box that is no valid scenario, or a radius whose obstacle
            contains the start pose (before anything is written).
        CbfsweepError: A run failed (an error in the simulation, not a collision).
    """
    from ..pipeline.sweep import execute, plan_runs, start_sweep

    budget, seed, strategy = settings.budget, settings.seed, settings.strategy
    restarts = settings.restarts
    optuna = _require("optuna", strategy)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    distributions, fixed = _box(optuna, uncertainty)
    for end in ("low", "high"):  # refused before anything is written
        ends = {p.name: getattr(p.distribution, end) for p in uncertainty.parameters}
        plan_runs(uncertainty.scenario(scenario, uncertainty.values(ends)), [spec], solver)
    resolved = resolve_solver(solver, effort_limits=scenario.torque_limits)
    recorded = {
        "falsify": strategy, "r_o": spec.r_o, "k1": spec.k1, "k2": spec.k2, "budget": budget,
        "seed": seed, "restarts": restarts, "uncertainty": uncertainty.as_dict(),
        "scenario": scenario.as_dict(),
    }  # fmt: skip
    sweep_id = start_sweep(
        store, name=f"{SEARCH_SWEEP_PREFIX}falsify",
        grid_json=json.dumps(recorded, sort_keys=True), scenario=scenario, solver=resolved,
        n_runs=budget,
    )  # fmt: skip
    protects_arm = scenario.bodies != "ee"
    trials: list[Trial] = []
    seen: set[str] = set()
    new_runs = 0
    for r, size in enumerate(settings.rounds):
        study = optuna.create_study(direction="minimize", sampler=_sampler(strategy, seed, r))
        for _ in range(size):
            trial = study.ask(distributions)
            values = uncertainty.values({**fixed, **trial.params})
            case = uncertainty.scenario(scenario, values)
            done = execute(store, plan_runs(case, [spec], resolved), sweep=sweep_id)
            new_runs += done.simulated
            found = _trial(values, done.rows[0], protects_arm)
            study.tell(trial, found.objective)
            seen.add(found.run_id)
            trials.append(found)
            logger.info("falsify %d/%d: %s -> %s", len(trials), budget, values, found.status)
    store.finish_sweep(sweep_id)
    worst = min(trials, key=lambda t: t.objective)
    return FalsifyResult(
        worst, uncertainty.scenario(scenario, worst.values), tuple(trials), len(seen), new_runs,
        sweep_id,
    )  # fmt: skip


__all__ = [
    "DIVERGED_CLEARANCE",
    "STRATEGIES",
    "FalsifyResult",
    "FalsifySettings",
    "Trial",
    "check_strategy",
    "falsify",
    "run_clearance",
]
