"""What ``search``, ``compare-search`` and ``build-dataset`` share: their options and settings.

The option aliases of Algorithm 1 and of the search (strategy, seed, effort, scenario,
solver), the settings checked before any work (:func:`search_settings`), an oracle opened on a
swept database (:func:`open_oracle`) and Optuna kept quiet (:func:`quiet_optuna`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from ..core.config import load_scenario, scenario_hash
from ..core.uncertainty import uncertainty_of_file
from ..exceptions import ConfigError
from ..pipeline.samples import MAX_SAMPLES, Samples
from ..results.robust import RobustSettings
from ..results.store import Store
from ..search import DEFAULT_BUDGET, STRATEGIES, History, check_budget, make_strategy
from ..search.greedy import GreedyParams
from ..search.modes import SearchSettings
from ..search.oracle import GridOracle
from ..search.robust_search import RobustSearch
from .common import MAX_COUNT, MAX_SEED, strict_float

GammaOption = Annotated[
    float | None,
    typer.Option(
        "--gamma", parser=strict_float, help="Algorithm 1: gain step γ = s1 = s2 (default 10)."
    ),
]
IOption = Annotated[
    int | None,
    typer.Option(
        "--i",
        max=MAX_COUNT,
        help="Algorithm 1: consecutive decreases within κ1 → next κ1 (default 1).",
    ),
]
JOption = Annotated[
    int | None,
    typer.Option(
        "--j",
        max=MAX_COUNT,
        help="Algorithm 1: consecutive decreases across κ1 → stop (default 1).",
    ),
]
RatioOption = Annotated[
    float | None,
    typer.Option(
        "--ratio", parser=strict_float, help="Algorithm 1: κ2 ≥ ratio·κ1 → next κ1 (default 1.3)."
    ),
]
EffortOption = Annotated[
    str, typer.Option("--effort", help="Effort of the score: ctrl_effort or ctrl_effort_dyn.")
]
ScenarioOption = Annotated[
    Path | None,
    typer.Option("--scenario", help="TOML file whose [scenario] overrides defaults."),
]
ScenarioHashOption = Annotated[
    str | None,
    typer.Option("--scenario-hash", help="Oracle: the scenario when the database holds several."),
]
SolverOption = Annotated[
    str | None,
    typer.Option("--solver", help="QP path (default auto; oracle: the database's only one)."),
]

SearchStrategyOption = Annotated[
    str, typer.Option("--strategy", help="greedy (Algorithm 1), random, tpe or cmaes.")
]
#: Largest --budget of an oracle search (search --oracle, compare-search): its cost grows
#: with the square of the budget (about 13 s for random at 4000 proposals on one radius).
MAX_ORACLE_BUDGET = 5_000
SearchSeedOption = Annotated[
    int, typer.Option("--seed", max=MAX_SEED, help="Seed of random, tpe and cmaes.")
]


def quiet_optuna(verbose: bool) -> None:
    """Optuna logs every trial at INFO on its own handler; keep it to warnings.

    Only called when an Optuna strategy will run (importing optuna takes about a second).
    """
    try:
        import optuna
    except ImportError:
        return
    optuna.logging.set_verbosity(logging.DEBUG if verbose else logging.WARNING)


def search_settings(
    strategy: str,
    budget: int | None,
    seed: int,
    effort: str,
    gamma: float | None,
    i: int | None,
    j: int | None,
    ratio: float | None,
) -> SearchSettings:
    """The search settings of the options, checked before any work."""
    if strategy not in STRATEGIES:
        raise ConfigError(f"unknown strategy {strategy!r}; available: {', '.join(STRATEGIES)}")
    options = (("--gamma", gamma), ("--i", i), ("--j", j), ("--ratio", ratio))
    given = [name for name, value in options if value is not None]
    if strategy != "greedy" and given:
        raise ConfigError(f"{', '.join(given)}: Algorithm 1 options, for --strategy greedy only")
    make_strategy(strategy, seed=seed, params=GreedyParams.from_options(gamma, i, j, ratio))
    check_budget(budget)
    if budget is None and strategy != "greedy":
        budget = DEFAULT_BUDGET
    History(effort)  # validates the effort
    return SearchSettings(
        strategy, budget, seed, effort, {"gamma": gamma, "i": i, "j": j, "ratio": ratio}
    )


def open_oracle(
    db: Path, scenario: Path | None, scenario_key: str | None, solver: str | None
) -> tuple[Store, GridOracle]:
    if scenario_key is None and scenario is not None:
        scenario_key = scenario_hash(load_scenario(scenario))
    store = Store.open(db, read_only=True)
    try:
        return store, GridOracle.from_store(store, scenario_key, solver)
    except BaseException:
        store.close()
        raise


RobustOption = Annotated[
    bool,
    typer.Option(
        "--robust",
        help="Score each proposal by the robust score: run it also on --samples N sampled "
        "plants (docs/search.md).",
    ),
]
SamplesOption = Annotated[
    int | None,
    typer.Option(
        "--samples",
        min=1,
        max=MAX_SAMPLES,
        help="--robust: sampled plants per gain pair (the same N for every pair).",
    ),
]
UncertaintyOption = Annotated[
    Path | None,
    typer.Option(
        "--uncertainty",
        help="--robust: TOML file with an [uncertainty] table (default: the scenario file's).",
    ),
]
AlphaOption = Annotated[
    float | None,
    typer.Option(
        "--alpha",
        parser=strict_float,
        metavar="FRACTION",
        help="--robust: the fraction of samples that may be unsafe (default 0).",
    ),
]
MarginOption = Annotated[
    float | None,
    typer.Option(
        "--margin",
        parser=strict_float,
        metavar="METRES",
        help="--robust: clearance a safe sample and a good nominal run need [m] (default 0).",
    ),
]


@dataclass(frozen=True)
class RobustOptions:
    """The options of a robust search as given (None: not given)."""

    robust: bool
    samples: int | None
    uncertainty: Path | None
    alpha: float | None
    margin: float | None


def robust_search_of(
    options: RobustOptions, seed: int, effort: str, default_file: Path | None
) -> RobustSearch | None:
    """The samples and settings of ``--robust`` (None without it), checked before any work.

    The ``[uncertainty]`` table is ``--uncertainty FILE``'s, else ``default_file``'s (the
    ``--scenario`` file of ``search``, the ``--family`` file of ``build-dataset``), as ``run
    --samples`` takes the grid file's; ``--seed`` seeds the draws.
    """
    if not options.robust:
        given = [
            flag
            for flag, value in (
                ("--samples", options.samples),
                ("--uncertainty", options.uncertainty),
                ("--alpha", options.alpha),
                ("--margin", options.margin),
            )
            if value is not None
        ]
        if given:
            raise ConfigError(
                f"{', '.join(given)}: options of the robust score, with --robust only"
            )
        return None
    if options.samples is None:
        raise ConfigError("--robust needs --samples N (the number of sampled plants per pair)")
    uncertainty = uncertainty_of_file(options.uncertainty, default_file, needed_by="robust")
    samples = Samples(uncertainty, options.samples, seed)
    settings = RobustSettings(
        options.alpha or 0.0, options.margin or 0.0, effort=effort, safety="ee"
    )
    return RobustSearch(samples, settings)
