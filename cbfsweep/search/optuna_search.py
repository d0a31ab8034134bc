"""TPE and CMA-ES through Optuna's ask/tell interface (the optional ``search`` extra).

Both search κ1, κ2 ∈ [k_min, k_max] on a log scale (``FloatDistribution(log=True)``), in an
in-memory study (``direction="maximize"``) whose sampler is seeded. Each trial's value is the
trial's score re-scored over every run of the search at the time it is told; later runs may
lower the minima and hence the true score of earlier trials, which Optuna is not told (its
trials are immutable). Proposals are rounded to 4 significant digits, so a repeated value
reuses its run.

Only ask/tell is used: ``study.optimize`` and ``GridSampler`` are not (GridSampler duplicates
trials, see NOTES.md; the exhaustive grid is the sweep's job).

A warm start (``warm``: gains known to be good nearby, ``cbfsweep build-dataset``) is the first
trial (``study.enqueue_trial``); CMA-ES is also centred on it (``x0``) with a third of its
default spread (``sigma0`` = 1/18 of the log box instead of 1/6).
"""

from __future__ import annotations

import importlib
import warnings
from dataclasses import dataclass, field
from typing import Any

from ..exceptions import CbfsweepError, ConfigError
from .history import Gains, History, SearchSpace, round_gain

SAMPLERS = ("tpe", "cmaes")
#: CMA-ES's first spread around a warm start, in Optuna's [0, 1]-scaled (log) space: a third
#: of its default 1/6.
WARM_SIGMA0 = 1.0 / 18.0


def _require(module: str, strategy: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError:
        raise CbfsweepError(
            f"strategy {strategy} needs the optional package {module.split('.')[0]!r}, which is "
            "not installed; install the search extra: pip install 'cbfsweep[search]'"
        ) from None


@dataclass
class OptunaSearch:
    """An Optuna sampler (``tpe`` or ``cmaes``) driven through ``study.ask``/``study.tell``."""

    sampler: str
    space: SearchSpace = field(default_factory=SearchSpace)
    seed: int = 0
    warm: Gains | None = None
    name: str = field(init=False)
    _study: Any = field(init=False, repr=False)
    _distributions: dict[str, Any] = field(init=False, repr=False)
    _trial: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise ConfigError(
                f"unknown Optuna sampler {self.sampler!r}; available: {', '.join(SAMPLERS)}"
            )
        self.name = self.sampler
        optuna = _require("optuna", self.sampler)
        if self.sampler == "cmaes":
            _require("cmaes", self.sampler)
            if self.warm is None:
                sampler = optuna.samplers.CmaEsSampler(seed=self.seed)
            else:  # centred on the warm gains with a third of the default spread
                with warnings.catch_warnings():  # x0, sigma0: deprecated since Optuna 4.9
                    warnings.simplefilter("ignore")
                    sampler = optuna.samplers.CmaEsSampler(
                        x0={"k1": self.warm.k1, "k2": self.warm.k2},
                        sigma0=WARM_SIGMA0,
                        seed=self.seed,
                    )
        else:
            sampler = optuna.samplers.TPESampler(seed=self.seed)
        self._study = optuna.create_study(direction="maximize", sampler=sampler)
        if self.warm is not None:  # the first trial
            self._study.enqueue_trial({"k1": self.warm.k1, "k2": self.warm.k2})
        distribution = optuna.distributions.FloatDistribution
        self._distributions = {
            "k1": distribution(self.space.k_min, self.space.k_max, log=True),
            "k2": distribution(self.space.k_min, self.space.k_max, log=True),
        }

    def ask(self) -> Gains:
        if self._trial is not None:
            raise CbfsweepError("ask() called twice without tell()")
        self._trial = self._study.ask(self._distributions)
        params = self._trial.params
        return Gains(round_gain(params["k1"]), round_gain(params["k2"]))

    def tell(self, history: History) -> None:
        if self._trial is None:
            raise CbfsweepError("tell() called without ask()")
        self._study.tell(self._trial, float(history.scores[-1]))
        self._trial = None
