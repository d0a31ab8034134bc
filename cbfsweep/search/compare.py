"""Benchmark of the strategies on a full sweep, in oracle mode (``cbfsweep compare-search``).

For each radius r_o of the sweep, every strategy searches against the
:class:`~cbfsweep.search.oracle.GridOracle` (nearest grid point in log-κ space), the stochastic
ones once per seed. What is measured:

- **grid best**: the highest score of the radius when *all* its grid runs are scored together
  (the scoring a full sweep gets: minima over all good grid runs of that r_o).
- **found**: the strategy's answer, i.e. its incumbent (best by its own scores, normalised over
  the runs it simulated), scored on the grid's scale: its *grid* score. Scoring the answer on
  the grid's scale makes regrets comparable (its own score is relative to the runs it saw and
  is 1 whenever one run dominates what it saw).
- **regret** = 1 − grid score(found) / grid best (0: it found the grid's best run).
- **simulations to within δ**: the first number of simulations n after which the incumbent's
  grid score is ≥ (1 − δ)·grid best, i.e. the cost had the search been stopped at n; for
  δ = 1 % and 5 %. ``None`` when never reached.

A radius without any good grid run has no grid best; its regrets are NaN.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd

from ..exceptions import ConfigError
from . import DEFAULT_BUDGET, STRATEGIES, SearchResult, check_budget, make_strategy, run_search
from .greedy import GreedyParams
from .oracle import GridOracle

logger = logging.getLogger(__name__)

#: Thresholds reported, as fractions of the grid best.
WITHIN = (0.01, 0.05)
#: Strategies whose result does not depend on a seed (run once).
DETERMINISTIC = ("greedy",)


@dataclass(frozen=True)
class Trial:
    """One search of the benchmark.

    Attributes:
        r_o: Obstacle radius [m].
        strategy: Strategy name.
        seed: Seed (0 for the deterministic greedy).
        simulations: Distinct grid runs consulted.
        proposals: Proposals answered (repeats included).
        stop_reason: Why it stopped.
        k1, k2: The gains it returned.
        own_score: Their score among the search's own runs.
        grid_score: Their score among all grid runs of r_o.
        grid_best: The best grid score of r_o.
        regret: 1 − grid_score / grid_best (NaN without a good grid run).
        visited_regret: The same for the best (by grid score) of all runs it consulted: how
            much of the regret is choosing (its own scores) rather than exploring.
        to_1pct, to_5pct: Simulations until within 1 % / 5 % of grid_best, or None.
        curve: grid_score(incumbent after n simulations) / grid_best, n = 1 … simulations.
    """

    r_o: float
    strategy: str
    seed: int
    simulations: int
    proposals: int
    stop_reason: str
    k1: float
    k2: float
    own_score: float
    grid_score: float
    grid_best: float
    regret: float
    visited_regret: float
    to_1pct: int | None
    to_5pct: int | None
    curve: tuple[float, ...]

    def as_row(self) -> dict[str, Any]:
        """Plain dict without the curve."""
        row = asdict(self)
        del row["curve"]
        return row


def _first_within(curve: Sequence[float], delta: float) -> int | None:
    for n, ratio in enumerate(curve, start=1):
        if ratio >= 1.0 - delta - 1e-12:
            return n
    return None


def measure(result: SearchResult, grid_scores: pd.Series, seed: int = 0) -> Trial:
    """Score a search's answers on the grid's scale (see the module docstring)."""
    grid_best = float(grid_scores.max()) if len(grid_scores) else 0.0
    if grid_best > 0:
        curve = tuple(float(grid_scores[t.run_id]) / grid_best for t in result.trace)
        found = float(grid_scores[result.best.run_id])
        regret = 1.0 - found / grid_best
        visited = max(float(grid_scores[r]) for r in result.history.run_ids)
        visited_regret = 1.0 - visited / grid_best
    else:
        curve = tuple(math.nan for _ in result.trace)
        found = float(grid_scores.get(result.best.run_id, 0.0))
        regret = visited_regret = math.nan
    return Trial(
        r_o=result.r_o,
        strategy=result.strategy,
        seed=seed,
        simulations=result.simulations,
        proposals=result.proposals,
        stop_reason=result.stop_reason,
        k1=result.best.k1,
        k2=result.best.k2,
        own_score=result.best.score,
        grid_score=found,
        grid_best=grid_best,
        regret=regret,
        visited_regret=visited_regret,
        to_1pct=_first_within(curve, WITHIN[0]) if grid_best > 0 else None,
        to_5pct=_first_within(curve, WITHIN[1]) if grid_best > 0 else None,
        curve=curve,
    )


@dataclass(frozen=True)
class BenchmarkSettings:
    """What the benchmark runs: which strategies, how many seeds, their budgets and score.

    Attributes:
        strategies: Strategy names.
        seeds: Seeds per stochastic strategy, ≥ 1.
        budget: Simulations allowed to the strategies without a stopping rule.
        greedy_budget: Simulations allowed to greedy (default: none, its own stopping rule).
        effort: Effort column of the score.
        params: Algorithm 1's parameters (None: defaults).

    Raises:
        ConfigError: A bad seed count or budget, or an unknown strategy.
    """

    strategies: Sequence[str] = STRATEGIES
    seeds: int = 5
    budget: int = DEFAULT_BUDGET
    greedy_budget: int | None = None
    effort: str = "ctrl_effort"
    params: GreedyParams | None = None

    def __post_init__(self) -> None:
        seeds = self.seeds
        if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
            raise ConfigError(f"seeds must be a whole number ≥ 1, got {seeds!r}")
        check_budget(self.budget)
        check_budget(self.greedy_budget)
        for name in self.strategies:
            if name not in STRATEGIES:
                raise ConfigError(f"unknown strategy {name!r}; available: {', '.join(STRATEGIES)}")


def benchmark(
    oracle: GridOracle,
    settings: BenchmarkSettings | None = None,
    *,
    radii: Sequence[float] | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[Trial]:
    """Every strategy on every radius of ``oracle`` (stochastic ones with seeds 0 … seeds−1).

    Args:
        oracle: The full sweep.
        settings: The strategies, seeds, budgets and score (None: the defaults).
        radii: Radii to benchmark (default: all of the sweep's).
        progress: Called with a short label before each search.
    """
    settings = BenchmarkSettings() if settings is None else settings
    effort = settings.effort
    radii = tuple(oracle.radii if radii is None else radii)
    trials: list[Trial] = []
    for r_o in radii:
        grid_scores = oracle.grid_scores(r_o, effort)
        for name in settings.strategies:
            for seed in range(1 if name in DETERMINISTIC else settings.seeds):
                if progress is not None:
                    progress(f"r_o={r_o:g} {name} seed {seed}")
                strategy = make_strategy(name, seed=seed, params=settings.params)
                result = run_search(
                    strategy,
                    oracle,
                    r_o,
                    budget=settings.greedy_budget if name in DETERMINISTIC else settings.budget,
                    effort=effort,
                )
                trials.append(measure(result, grid_scores, seed))
    return trials


def _median_int(values: list[Any]) -> float:
    """Median of the values that are set (None and NaN mean "never reached")."""
    reached = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    return float(np.median(reached)) if reached else math.nan


def summarise(trials: Sequence[Trial]) -> pd.DataFrame:
    """One row per (r_o, strategy): means over seeds, medians of the simulations to 1 %/5 %.

    Columns: r_o, strategy, seeds, simulations (mean), regret_mean, regret_max,
    visited_regret_mean,
    to_1pct (median over the seeds that got there), reached_1pct (how many did), to_5pct,
    reached_5pct, grid_best.
    """
    rows = []
    frame = pd.DataFrame([t.as_row() for t in trials])
    for (r_o, strategy), part in frame.groupby(["r_o", "strategy"], sort=False):
        rows.append(
            {
                "r_o": r_o,
                "strategy": strategy,
                "seeds": len(part),
                "simulations": float(part["simulations"].mean()),
                "regret_mean": float(part["regret"].mean()),
                "regret_max": float(part["regret"].max()),
                "visited_regret_mean": float(part["visited_regret"].mean()),
                "to_1pct": _median_int(list(part["to_1pct"])),
                "reached_1pct": int(pd.to_numeric(part["to_1pct"]).notna().sum()),
                "to_5pct": _median_int(list(part["to_5pct"])),
                "reached_5pct": int(pd.to_numeric(part["to_5pct"]).notna().sum()),
                "grid_best": float(part["grid_best"].iloc[0]),
            }
        )
    return pd.DataFrame(rows)


def grid_context(oracle: GridOracle, effort: str = "ctrl_effort") -> pd.DataFrame:
    """Per r_o: grid runs, good runs, the grid's best gains and score, and how many grid runs
    are within 1 % and 5 % of it (how hard the target is to hit)."""
    rows = []
    for r_o in oracle.radii:
        scores = oracle.grid_scores(r_o, effort)
        points = oracle.grid_points(r_o)
        best = float(scores.max())
        top = points.iloc[int(np.argmax(scores.to_numpy()))]
        rows.append(
            {
                "r_o": r_o,
                "grid_runs": len(points),
                "good_runs": int(points["good_run"].sum()),
                "best_k1": float(top["k1"]),
                "best_k2": float(top["k2"]),
                "grid_best": best,
                "within_1pct": int((scores >= 0.99 * best).sum()) if best > 0 else 0,
                "within_5pct": int((scores >= 0.95 * best).sum()) if best > 0 else 0,
            }
        )
    return pd.DataFrame(rows)


def context_markdown(context: pd.DataFrame) -> str:
    """:func:`grid_context` as a Markdown table."""
    lines = [
        "| r_o [m] | grid runs | good | grid best (κ1, κ2) | grid best score "
        "| grid runs within 1 % | within 5 % |",
        "|---:|---:|---:|---|---:|---:|---:|",
    ]
    for row in context.to_dict("records"):
        lines.append(
            f"| {float(row['r_o']):g} | {int(row['grid_runs'])} | {int(row['good_runs'])} "
            f"| ({float(row['best_k1']):g}, {float(row['best_k2']):g}) "
            f"| {float(row['grid_best']):.4f} | {int(row['within_1pct'])} "
            f"| {int(row['within_5pct'])} |"
        )
    return "\n".join(lines)


def greedy_goal(
    trials: Sequence[Trial], quarter: int = DEFAULT_BUDGET, tolerance: float = 0.05
) -> str:
    """One sentence: the radii where greedy's answer is / is not within ``tolerance`` of the
    grid best with at most ``quarter`` simulations (its own stopping rule)."""
    mine = [t for t in trials if t.strategy == "greedy"]
    if not mine:
        return ""
    met = [t for t in mine if t.simulations <= quarter and t.regret <= tolerance]
    missed = [t for t in mine if t not in met]
    text = (
        f"Greedy (Algorithm 1) stops within {quarter} simulations with a regret ≤ "
        f"{100 * tolerance:g} % at {len(met)} of {len(mine)} radii"
    )
    if missed:
        detail = ", ".join(
            f"r_o = {t.r_o:g} m ({t.simulations} simulations, regret {100 * t.regret:.1f} %)"
            for t in missed
        )
        return f"{text}; it does NOT at {detail}."
    return f"{text}: every radius."


def _cell(median: float, reached: int, seeds: int) -> str:
    if reached == 0:
        return "never"
    text = f"{median:.0f}" if float(median).is_integer() else f"{median:.1f}"
    return text if reached == seeds else f"{text} ({reached}/{seeds})"


#: Column headers of the summary as :func:`summary_cells` gives it (the rich table's).
SUMMARY_COLUMNS = (
    "r_o",
    "strategy",
    "seeds",
    "sims",
    "regret mean",
    "regret max",
    "best visited",
    "sims to 1 %",
    "sims to 5 %",
)


def summary_cells(summary: pd.DataFrame) -> list[list[str]]:
    """The summary as text cells, one list per row (:data:`SUMMARY_COLUMNS`; regret in %;
    "never": not within δ in any seed)."""
    rows = []
    for row in summary.to_dict("records"):
        seeds = int(row["seeds"])
        mean, worst = float(row["regret_mean"]), float(row["regret_max"])
        visited = float(row["visited_regret_mean"])
        regret = (
            ["n/a", "n/a", "n/a"]
            if math.isnan(mean)
            else [f"{100 * mean:.1f} %", f"{100 * worst:.1f} %", f"{100 * visited:.1f} %"]
        )
        rows.append(
            [
                f"{float(row['r_o']):g}",
                str(row["strategy"]),
                str(seeds),
                f"{float(row['simulations']):.1f}",
                *regret,
                _cell(float(row["to_1pct"]), int(row["reached_1pct"]), seeds),
                _cell(float(row["to_5pct"]), int(row["reached_5pct"]), seeds),
            ]
        )
    return rows


def markdown_table(summary: pd.DataFrame) -> str:
    """The summary as a Markdown table (the cells of :func:`summary_cells`)."""
    lines = [
        "| r_o [m] | strategy | seeds | simulations | regret mean | regret max "
        "| best visited: regret mean | sims to 1 % | sims to 5 % |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    lines += ["| " + " | ".join(cells) + " |" for cells in summary_cells(summary)]
    return "\n".join(lines)


#: The values of Algorithm 1's parameters tried by :func:`tune_greedy` (ratio: the paper's 1.3).
TUNE_GAMMAS = (1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0)
TUNE_IS = (1, 2, 3)
TUNE_JS = (1, 2, 3)


def tune_greedy(
    oracle: GridOracle,
    *,
    gammas: Sequence[float] = TUNE_GAMMAS,
    i_values: Sequence[int] = TUNE_IS,
    j_values: Sequence[int] = TUNE_JS,
    ratio: float = GreedyParams.ratio,
    quarter: int = DEFAULT_BUDGET,
    tolerance: float = 0.05,
    effort: str = "ctrl_effort",
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Algorithm 1 for every (γ, i, j) on every radius, in oracle mode (the paper's proposal).

    A radius *passes* when the search stops within ``quarter`` simulations with a regret of
    at most ``tolerance``. Returns ``(summary, held_out)``: per (γ, i, j) the radii passed,
    the mean and max simulations and regrets (sorted best first: most radii passed, then the
    lowest mean regret, then the fewest mean simulations); and, per radius, the (γ, i, j)
    that the same ranking picks from the *other* radii and how it does on the held-out one
    (leave-one-radius-out).

    Raises:
        ConfigError: The sweep has fewer than 2 radii (leave-one-radius-out needs another one).
    """
    if len(oracle.radii) < 2:
        raise ConfigError(
            "tuning Algorithm 1 picks (γ, i, j) on the other radii of each one (leave one radius "
            f"out), so it needs a sweep of at least 2 radii; this one has {len(oracle.radii)} "
            f"(r_o = {', '.join(f'{r:g}' for r in oracle.radii)} m)"
        )
    frame = _tune_trials(oracle, gammas, i_values, j_values, ratio, quarter, tolerance, effort)
    return _rank_settings(frame), _held_out_settings(frame, oracle.radii)


def _tune_trials(
    oracle: GridOracle,
    gammas: Sequence[float],
    i_values: Sequence[int],
    j_values: Sequence[int],
    ratio: float,
    quarter: int,
    tolerance: float,
    effort: str,
) -> pd.DataFrame:
    """One row per (γ, i, j, r_o): Algorithm 1's simulations and regret, and whether it passed."""
    rows = []
    for gamma in gammas:
        for i in i_values:
            for j in j_values:
                for r_o in oracle.radii:
                    params = GreedyParams(gamma=gamma, i=i, j=j, ratio=ratio)
                    strategy = make_strategy("greedy", params=params)
                    result = run_search(strategy, oracle, r_o, effort=effort)
                    trial = measure(result, oracle.grid_scores(r_o, effort))
                    rows.append(
                        {
                            "gamma": gamma,
                            "i": i,
                            "j": j,
                            "r_o": r_o,
                            "simulations": trial.simulations,
                            "regret": trial.regret,
                            "passed": bool(
                                trial.simulations <= quarter and trial.regret <= tolerance
                            ),
                        }
                    )
    return pd.DataFrame(rows)


def _rank_settings(part: pd.DataFrame) -> pd.DataFrame:
    """Per (γ, i, j) of ``part``: radii passed, simulations and regrets, best first."""
    summary = (
        part.groupby(["gamma", "i", "j"])
        .agg(
            passed=("passed", "sum"),
            sims_mean=("simulations", "mean"),
            sims_max=("simulations", "max"),
            regret_mean=("regret", "mean"),
            regret_max=("regret", "max"),
        )
        .reset_index()
    )
    return summary.sort_values(
        ["passed", "regret_mean", "sims_mean"], ascending=[False, True, True], kind="stable"
    ).reset_index(drop=True)


def _held_out_settings(frame: pd.DataFrame, radii: Sequence[float]) -> pd.DataFrame:
    """Per radius: the (γ, i, j) ranked first on the other radii, and how it does on this one."""
    held_out = []
    for r_o in radii:
        choice = _rank_settings(frame[frame["r_o"] != r_o]).iloc[0]
        mask = (
            (frame["r_o"] == r_o)
            & (frame["gamma"] == choice["gamma"])
            & (frame["i"] == choice["i"])
            & (frame["j"] == choice["j"])
        )
        test = frame[mask].iloc[0]
        held_out.append(
            {
                "r_o": r_o,
                "gamma": float(choice["gamma"]),
                "i": int(choice["i"]),
                "j": int(choice["j"]),
                "simulations": int(test["simulations"]),
                "regret": float(test["regret"]),
                "passed": bool(test["passed"]),
            }
        )
    return pd.DataFrame(held_out)
