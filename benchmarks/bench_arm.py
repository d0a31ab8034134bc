"""Cost of a control step with whole-arm and multi-obstacle barriers, side by side (issue 11).

Run with ``make bench-arm``. In one process, each repetition times one run of each case one
right after the other (CPU time of this thread, ``time.thread_time``), and the ratios to the
paper step are taken within a repetition before their median is reported:

- ``paper``: the paper's end-effector sphere and one obstacle;
- ``arm``: the builtin UR10 sphere model (25 spheres + the end effector) and one obstacle;
- ``arm, 3 obstacles``: the same with the three obstacles of docs/grids/three_obstacles.toml;

each with the filter inactive (the obstacles moved 5 m up: every b ≥ 0 at every step) and
active (the real obstacles; r_o = 0.6 m, κ = (15, 5)). Then the multi-row QPs of a real
whole-arm run, solved by the default path (closed form where exact, else daqp) and by
Clarabel: the time per solve and the largest difference (the two must agree to 1e-6).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from cbfsweep.core.cbf import SafetyFilter
from cbfsweep.core.config import ObstacleSpec, RunSpec, Scenario, load_scenario
from cbfsweep.core.simulate import Simulator

SPEC = RunSpec(0.6, 15.0, 5.0)
AWAY = (0.0, 0.0, 5.0)


def cases() -> dict[str, Scenario]:
    three = load_scenario("docs/grids/three_obstacles.toml")
    far = tuple(
        ObstacleSpec(
            radius=o.radius,
            centre=o.centre,
            phase=o.phase,
            offset=tuple(a + b for a, b in zip(o.offset, AWAY, strict=True)),
            velocity=o.velocity,
        )
        for o in three.obstacles
    )
    return {
        "paper, inactive": Scenario(obstacle_offset=AWAY),
        "paper, active": Scenario(),
        "arm, inactive": Scenario(bodies="arm", obstacle_offset=AWAY),
        "arm, active": Scenario(bodies="arm"),
        "arm, 3 obstacles, inactive": three.replace(obstacles=[o.as_dict() for o in far]),
        "arm, 3 obstacles, active": three,
    }


def batch_us(scenario: Scenario) -> float:
    """CPU µs per run-step of 49 runs through ``run_batch`` (every other paper gain on both
    axes at r_o = 0.6 m) on a fresh simulator: what a sweep pays, meshes included."""
    from cbfsweep.pipeline.grids import PAPER_GAINS

    gains = PAPER_GAINS[::2]
    specs = [RunSpec(SPEC.r_o, k1, k2) for k1 in gains for k2 in gains]
    sim = Simulator(scenario)
    started = time.thread_time()
    sim.run_batch(specs)
    return (time.thread_time() - started) / (len(specs) * scenario.steps) * 1e6


def step_us(sim: Simulator) -> float:
    started = time.thread_time()
    sim.run(SPEC)
    return (time.thread_time() - started) / sim.scenario.steps * 1e6


def qp_states(sim: Simulator) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(A, b, τ_nom) of every multi-row QP a run hands to the filter with a violated row."""
    states: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    solve = SafetyFilter.solve_batch

    def record(self: SafetyFilter, A: np.ndarray, b: np.ndarray, tau=None, M_inv=None):  # type: ignore[no-untyped-def]
        for i in range(len(b)):
            if b.shape[1] > 1 and (b[i] < 0).any():
                t = tau[i] if tau is not None else np.zeros(A.shape[2])
                states.append((A[i].copy(), b[i].copy(), t.copy()))
        return solve(self, A, b, tau, M_inv)

    SafetyFilter.solve_batch = record  # type: ignore[method-assign]
    try:
        sim.run(SPEC)
    finally:
        SafetyFilter.solve_batch = solve  # type: ignore[method-assign]
    return states


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--batch", action="store_true", help="49 runs through run_batch instead")
    args = parser.parse_args()
    if args.batch:
        per_step = {name: batch_us(sc) for name, sc in cases().items()}
        print(f"{'case (49-run batch)':32s} {'µs/run-step':>12s} {'× paper (same activity)':>24s}")
        for name, value in per_step.items():
            base = "paper, inactive" if "inactive" in name else "paper, active"
            print(f"{name:32s} {value:12.2f} {value / per_step[base]:24.2f}")
        return 0
    sims = {name: Simulator(sc) for name, sc in cases().items()}
    times: dict[str, list[float]] = {name: [] for name in sims}
    for _ in range(args.reps):
        for name, sim in sims.items():
            times[name].append(step_us(sim))
    print(f"{'case':32s} {'µs/step':>9s} {'× paper (same activity)':>24s}")
    for name, values in times.items():
        base = "paper, inactive" if "inactive" in name else "paper, active"
        ratios = [v / p for v, p in zip(values, times[base], strict=True)]
        print(f"{name:32s} {statistics.median(values):9.1f} {statistics.median(ratios):24.2f}")
    states = qp_states(sims["arm, active"])
    default = SafetyFilter(6, sims["arm, active"].locked, "closed-form")
    clarabel = SafetyFilter(6, sims["arm, active"].locked, "clarabel")
    worst, t_default, t_clarabel = 0.0, 0.0, 0.0
    for A, b, tau in states:
        t0 = time.thread_time()
        x, _ = default.solve_rows(A, b, tau)
        t1 = time.thread_time()
        y, _ = clarabel.solve_rows(A, b, tau)
        t2 = time.thread_time()
        t_default, t_clarabel = t_default + t1 - t0, t_clarabel + t2 - t1
        worst = max(worst, float(np.abs(x - y).max() / max(1.0, np.abs(y).max())))
    n = max(len(states), 1)
    print(
        f"{len(states)} multi-row QPs of a real whole-arm run: "
        f"default {t_default / n * 1e6:.1f} µs, "
        f"Clarabel {t_clarabel / n * 1e6:.1f} µs per solve; largest relative difference {worst:.1e}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
