"""Random search, the floor every guided search must beat.

Each proposal is drawn independently and log-uniformly over the search box,
ln κ ~ U(ln k_min, ln k_max) for κ1 and κ2, then rounded to 4 significant digits (so a
repeated value reuses its run). It has no stopping rule: the budget ends it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .history import Gains, History, SearchSpace, round_gain


@dataclass
class RandomSearch:
    """Log-uniform random proposals from an explicit generator."""

    space: SearchSpace = field(default_factory=SearchSpace)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    name: str = "random"

    def ask(self) -> Gains:
        low, high = math.log(self.space.k_min), math.log(self.space.k_max)
        k1, k2 = np.exp(self.rng.uniform(low, high, size=2))
        return Gains(
            min(max(round_gain(float(k1)), self.space.k_min), self.space.k_max),
            min(max(round_gain(float(k2)), self.space.k_min), self.space.k_max),
        )

    def tell(self, history: History) -> None:
        """Random search learns nothing."""
