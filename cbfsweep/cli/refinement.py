"""``predict --refine N``: the local search from a prediction, and the lines it prints."""

from __future__ import annotations

from pathlib import Path

from ..core.config import RunSpec, Scenario
from ..pipeline.sweep import check_specs
from ..results.store import Store
from ..search import Gains, History, SearchSpace, Step
from ..search.refine import Refinement, check_refine_budget, refine_in_store
from .common import console, status


def refine_prediction(
    db: Path,
    scenario: Scenario,
    solver: str,
    r_o: float,
    k1: float,
    k2: float,
    budget: int,
    gain_range: tuple[float, float],
    quiet: bool,
) -> Refinement:
    """``predict --refine N``: the pattern search from the predicted (κ1, κ2), runs in ``db``.

    Everything is checked (budget, radius, solver, robot) before the database is opened.
    """
    check_refine_budget(budget)
    space = SearchSpace(float(gain_range[0]), float(gain_range[1]))
    start = Gains(k1, k2)
    check_specs(scenario, solver, [RunSpec(r_o, start.k1, start.k2)])
    with Store.create_or_open(db) as store:
        if quiet:
            return refine_in_store(store, scenario, solver, r_o, start, budget, space=space)
        with status("refine") as line:

            def update(step: Step, history: History) -> None:
                run = step.run
                line.update(
                    f"refine r_o = {r_o:g} m: {history.simulations}/{budget} simulations; "
                    f"last κ1 = {run.k1:g}, κ2 = {run.k2:g} {run.status}"
                )

            return refine_in_store(
                store, scenario, solver, r_o, start, budget, space=space, progress=update
            )


def print_refinement(refinement: Refinement) -> None:
    """The lines ``predict --refine`` prints after the prediction."""
    payload = refinement.as_dict()
    verdict = "a good run" if payload["good_run"] else f"NOT a good run ({payload['outcome']})"
    console.print(
        f"refined from κ1 = {payload['start_k1']:g}, κ2 = {payload['start_k2']:g} "
        f"({payload['start_outcome']}, score {payload['start_score']:.4f}) to "
        f"κ1 = {payload['k1']:g}, κ2 = {payload['k2']:g} ({verdict}, score "
        f"{payload['score']:.4f}; scores among the refinement's own runs)"
    )
    console.print(
        f"{payload['simulations']} of at most {payload['refine_budget']} simulations "
        f"({payload['new_runs']} new); stopped: {payload['stop_reason']}; "
        f"ctrl_effort {payload['ctrl_effort']:.1f} N·m·s, track_sep {payload['track_sep']:.4f} m·s"
    )
