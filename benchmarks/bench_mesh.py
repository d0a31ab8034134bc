"""Cost of a run's mesh clearance (``MeshClearance.min_clearance_path``) over every step.

Run with ``.venv/bin/python benchmarks/bench_mesh.py [--coal]``. For four paper runs of the
UR10 (r_o [m], κ1, κ2) and a stall that stays near the obstacle, each of 12000 steps (the
trajectory from the compiled run, ``kernel.run.filtered_run``), it prints the ms per run of

- the compiled branch and bound (``kernel/mesh.py``) with a head every ``HEAD_STRIDE``
  samples, and with a head at every sample (every sample's cover-ball bound from its forward
  kinematics), with the geometry-obstacle distances computed;
- with ``--coal``, the coal branch and bound on Pinocchio's poses (``min_clearance``), the
  reference, once.

Times are this thread's CPU time (``time.thread_time``), the median of 5 repetitions after a
warm-up call (numba's cache loaded). The figures go to docs/performance.md by hand.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from functools import partial

import numpy as np

from cbfsweep.core.compiled import run_inputs
from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.core.kernel.mesh import HEAD_STRIDE
from cbfsweep.core.kernel.run import filtered_run
from cbfsweep.core.meshes import MeshDistance
from cbfsweep.core.simulate import Simulator

RUNS = [
    RunSpec(0.2, 10.0, 10.0),
    RunSpec(0.4, 5.0, 30.0),
    RunSpec(0.6, 40.0, 15.0),
    RunSpec(0.15, 100.0, 100.0),
    RunSpec(0.6, 5.0, 60.0),  # a stall: the upper arm stays within 1.2 cm of its closest
]


def median_ms(call: Callable[[], MeshDistance], repeats: int = 5) -> tuple[float, MeshDistance]:
    """Median CPU time of ``call`` [ms] over ``repeats`` calls after one warm-up, and its
    result."""
    result = call()
    times = []
    for _ in range(repeats):
        start = time.thread_time()
        call()
        times.append(time.thread_time() - start)
    return 1e3 * statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--coal", action="store_true", help="also time coal's branch and bound")
    args = parser.parse_args()
    sim = Simulator(Scenario())
    meshes = sim._meshes
    assert meshes is not None
    print(f"load average {os.getloadavg()[0]:.2f}")
    print(f"{'run':>22} {'steps':>6} {'value [m]':>12} | stride {HEAD_STRIDE}: ms, evaluated "
          f"| stride 1: ms" + (" | coal: ms, calls" if args.coal else ""))  # fmt: skip
    for spec in RUNS:
        obstacles = sim.obstacles(spec.r_o)
        run = run_inputs(sim, spec, obstacles)
        done = filtered_run(*run)
        t = sim.reference[0][:done]
        qs = np.ascontiguousarray(run.out.Q[:done])
        centres = np.stack([o.centres(t) for o in obstacles], axis=1)
        radii = np.array([o.radius for o in obstacles])
        fast, result = median_ms(partial(meshes.min_clearance_path, qs, centres, radii))
        every, _ = median_ms(partial(meshes.min_clearance_path, qs, centres, radii, stride=1))
        cell = f"{spec.r_o}, {spec.k1:g}, {spec.k2:g}"
        line = (f"{cell:>22} {done:>6} {result.distance:>12.6f} | "
                f"{fast:8.2f} {result.evaluated:>6} | {every:8.2f}")  # fmt: skip
        if args.coal:
            start = time.thread_time()
            coal = meshes.min_clearance(qs, centres, radii)
            line += f" | {1e3 * (time.thread_time() - start):8.1f} {coal.evaluated:>6}"
            line += f" (Δ {coal.distance - result.distance:.1e} m)"
        print(line, flush=True)


if __name__ == "__main__":
    main()
