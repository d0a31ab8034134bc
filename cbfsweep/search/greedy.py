"""The paper's Algorithm 1: a score-guided walk over κ1 (outer) and κ2 (inner).

The pseudo-code, line by line as implemented (``docs/search.md`` has the full discussion)::

    1  κ1 ← 1, κ2 ← 1, s1 ← γ, s2 ← γ, bestScore ← 0
    2  while not stop:
    3      simulate (κ1, κ2)
    4      re-score this run and all previous runs of the search
    5      if thisRun.score > bestScore:                        # a new best
    6          κ2 ← κ2 + s2
    7          bestScore ← thisRun.score          # printed "thisRun.score = bestScore"
    8      else if i consecutive decreasing scores within κ1, or κ2 ≥ 1.3·κ1:
    9          κ1 ← κ1 + s1, κ2 ← 1                           # next κ1
   10      else:
   11          κ2 ← κ2 + s2
   12      stop after j consecutive decreasing scores across increasing κ1

Interpretations (each needed to run the printed text; all documented):

- Line 7 is printed the wrong way round ("thisRun.score = bestScore" would erase the score
  just measured and never raise bestScore); it is implemented as ``bestScore ← thisRun.score``.
- Because line 4 re-scores every run (minima over the good runs seen so far), a stored
  bestScore goes stale: the first good run always scores exactly 1, so a frozen bestScore
  could never be beaten. bestScore is therefore the highest *re-scored* score of the previous
  runs, i.e. "a new best" means this run is now strictly the best run of the search.
- "Decreasing" compares this run's re-scored score with the previous run at the same κ1;
  a run that does not decrease resets the count. Across κ1 the score of a κ1 is its best run;
  the count is updated when κ1 moves on.
- Line 10 is implied (otherwise the loop would rerun the same gains).
- Safeguards the printed text lacks: κ2 > k_max moves to the next κ1, κ1 > k_max stops.
- Gains are 1 + n·γ rounded to 9 decimals, so the same gains always give the same run id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..exceptions import ConfigError
from .history import Gains, History, SearchSpace


@dataclass(frozen=True)
class GreedyParams:
    """Algorithm 1's parameters.

    The defaults γ = 10, i = j = 1 were tuned in oracle mode on the paper grid (as the paper
    proposes); ``docs/search.md`` lists what was tried and how the choice generalises.

    Attributes:
        gamma: Step γ of both gains (s1 = s2 = γ), > 0.
        i: Consecutive decreasing scores within one κ1 that move on to the next κ1, ≥ 1.
        j: Consecutive decreasing scores across κ1 that stop the search, ≥ 1.
        ratio: κ2 ≥ ratio·κ1 moves on to the next κ1 (the paper's 1.3), > 0.
    """

    gamma: float = 10.0
    i: int = 1
    j: int = 1
    ratio: float = 1.3

    def __post_init__(self) -> None:
        g = self.gamma
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not math.isfinite(g) or g <= 0:
            raise ConfigError(f"gamma (the gain step γ) must be a positive number, got {g!r}")
        for name in ("i", "j"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a whole number ≥ 1, got {value!r}")
        r = self.ratio
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
            raise ConfigError(f"ratio (κ2/κ1 that ends a κ1) must be a positive number, got {r!r}")

    @classmethod
    def from_options(
        cls,
        gamma: float | None = None,
        i: int | None = None,
        j: int | None = None,
        ratio: float | None = None,
    ) -> GreedyParams:
        """The parameters with each ``None`` replaced by its default (``--gamma`` … unset)."""
        defaults = cls()
        return cls(
            gamma=defaults.gamma if gamma is None else gamma,
            i=defaults.i if i is None else i,
            j=defaults.j if j is None else j,
            ratio=defaults.ratio if ratio is None else ratio,
        )


@dataclass
class GreedySearch:
    """Algorithm 1 behind the ask/tell interface.

    ``transitions`` records, after each ``tell``, which branch was taken: ``new-best``
    (line 5–7), ``decreasing`` or ``ratio`` (line 8–9), ``next-k2`` (line 10–11),
    ``k2-range`` (safeguard), and a stop: ``stop-across`` (line 12) or ``stop-range``.

    ``start_row`` n starts line 1 at κ1 = 1 + n·γ instead of 1 (a warm start from gains known
    to be good nearby, ``cbfsweep build-dataset``); 0, the default, is the paper's algorithm.
    """

    params: GreedyParams = field(default_factory=GreedyParams)
    space: SearchSpace = field(default_factory=SearchSpace)
    name: str = "greedy"
    start_row: int = 0
    transitions: list[str] = field(default_factory=list)
    stop_reason: str | None = None
    _n1: int = 0
    _n2: int = 0
    _decreases: int = 0
    _across: int = 0
    _level: list[int] = field(default_factory=list)
    _previous_level: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = self.start_row
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ConfigError(f"start_row must be a whole number ≥ 0, got {n!r}")
        self._n1 = n

    def row_of(self, k1: float) -> int:
        """The row n whose κ1 = 1 + n·γ is nearest ``k1`` (within the search box)."""
        rows = math.floor((self.space.k_max - self.space.k_min) / self.params.gamma)
        return int(min(max(round((k1 - self.space.k_min) / self.params.gamma), 0), rows))

    def _gain(self, n: int) -> float:
        return round(self.space.k_min + n * self.params.gamma, 9)

    @property
    def k1(self) -> float:
        """Current κ1 = 1 + n1·γ."""
        return self._gain(self._n1)

    @property
    def k2(self) -> float:
        """Current κ2 = 1 + n2·γ."""
        return self._gain(self._n2)

    def ask(self) -> Gains | None:
        """Line 3: the gains to simulate next, or ``None`` once stopped."""
        if self.stop_reason is not None:
            return None
        return Gains(self.k1, self.k2)

    def tell(self, history: History) -> None:
        """Lines 4–12 for the run just answered (``history.steps[-1]``)."""
        scores = history.scores
        this_index = len(history) - 1
        this = float(scores[this_index])
        best_score = float(scores[:this_index].max()) if this_index > 0 else 0.0
        if self._level and this < float(scores[self._level[-1]]):
            self._decreases += 1
        else:
            self._decreases = 0
        self._level.append(this_index)
        if this > best_score:
            self.transitions.append("new-best")
            self._n2 += 1
        elif self._decreases >= self.params.i:
            self.transitions.append("decreasing")
            self._next_k1(history)
            return
        elif self.k2 >= self.params.ratio * self.k1:
            self.transitions.append("ratio")
            self._next_k1(history)
            return
        else:
            self.transitions.append("next-k2")
            self._n2 += 1
        if self.k2 > self.space.k_max:
            self.transitions.append("k2-range")
            self._next_k1(history)

    def _next_k1(self, history: History) -> None:
        """Line 9, then line 12's test on the κ1 just finished."""
        scores = history.scores
        level_best = max(float(scores[k]) for k in self._level)
        if self._previous_level:
            previous_best = max(float(scores[k]) for k in self._previous_level)
            self._across = self._across + 1 if level_best < previous_best else 0
        self._previous_level = self._level
        self._level = []
        self._decreases = 0
        self._n1 += 1
        self._n2 = 0
        if self._across >= self.params.j:
            self.transitions.append("stop-across")
            times = "once" if self.params.j == 1 else f"{self.params.j} times in a row"
            self.stop_reason = f"the best score per κ1 decreased {times} (Algorithm 1's stop)"
        elif self.k1 > self.space.k_max:
            self.transitions.append("stop-range")
            self.stop_reason = f"κ1 passed k_max = {self.space.k_max:g}"
