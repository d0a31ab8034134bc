"""Cost of one control step and of one run, measured side by side in one process.

Run with ``make bench`` (or ``.venv/bin/python benchmarks/bench_step.py``). It measures

(a) µs per control step of the default simulation: the time of
    ``Simulator(Scenario()).run(RunSpec(0.2, 10, 10))`` divided by its 12 000 steps;
(b) the same run with the QP solved by Clarabel through qpsolvers (``--solver clarabel``),
    and for reference by the other installed qpsolvers backends (daqp, quadprog);
(c) the floor: only the Pinocchio calls that one inactive step of the loop makes
    (forwardKinematics, updateFramePlacement, getFrameVelocity, getFrameClassicalAcceleration)
    and the two RNEAs of a step (τ_nom: ``rnea``, G: ``computeGeneralizedGravity``) in a tight
    loop over the 12 000 states of a real run of (a);
(d) the sweep's cost: the 49 runs of the bench grid (r_o = 0.2 m, every other paper gain on
    both axes) through ``run_batch``, CPU µs per run-step, including the mesh clearance (what
    a sweep pays per simulated step).

The machine is shared by several users and noisy, so

* every repetition times (c), (a) and each solver once, one right after the other, and the
  ratios are taken within a repetition before their median is reported;
* times are this thread's CPU time (``time.thread_time``), which excludes the time other
  processes hold the CPU; the wall time of a run is reported beside it.

``--baseline FILE`` also times another version of ``cbfsweep/simulate.py`` (for example
``git show 99e2b94:cbfsweep/simulate.py > /tmp/simulate_old.py``) interleaved with the
current one and prints the speed-up. The figures go to docs/performance.md by hand.

``--kernel`` times only the compiled kernel's step: CPU µs per step of ``filtered_run`` over the
12 paper runs of :data:`KERNEL_SPECS` (their arrays built once, the kernel warm), the least of
``--reps`` passes. ``--kernel-against WT[,WT...]`` does that in a fresh process for this
checkout and each other worktree (``git worktree add --detach DIR REV``; PYTHONPATH set to
it, so its own kernel runs), ``--rounds`` times in alternating order (ABBA), and prints each
one's median and its ratio to this checkout's, taken within a round.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import statistics
import subprocess
import sys
import time
import timeit
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import qpsolvers

from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.core.robot import Robot
from cbfsweep.core.simulate import Simulator

Array = npt.NDArray[np.float64]

SPEC = RunSpec(0.2, 10.0, 10.0)
#: The kernel's step is timed over these: r_o = 0.2 m, κ1 ∈ {5, 15, 40, 70} × κ2 ∈ {3, 10, 20}.
KERNEL_SPECS = [RunSpec(0.2, k1, k2) for k1 in (5.0, 15.0, 40.0, 70.0) for k2 in (3.0, 10.0, 20.0)]
#: Backends timed for reference besides Clarabel, when installed.
OTHER_SOLVERS = ("daqp", "quadprog")
#: What issue 2 asks of a step and of a run.
TARGET_STEP_RATIO = 3.0
TARGET_RUN_S = 0.3


def run_states(robot: Robot) -> list[tuple[Array, Array]]:
    """(q, q̇) at every control step of the default run, as separate arrays like the loop's."""
    every_step = Scenario(log_dt=Scenario().dt)
    cols = Simulator(every_step, robot=robot).run(SPEC).trajectory_columns()
    q = np.column_stack([cols[f"q_{i}"] for i in range(robot.nv)])
    v = np.column_stack([cols[f"v_{i}"] for i in range(robot.nv)])
    return [(np.array(qi), np.array(vi)) for qi, vi in zip(q, v, strict=True)]


def pinocchio_floor(robot: Robot, states: list[tuple[Array, Array]]) -> tuple[float, float]:
    """(CPU, wall) seconds per step of the loop's Pinocchio calls alone, over ``states``."""
    model, frame_id = robot.model, robot.frame_id
    data = model.createData()
    world = pin.LOCAL_WORLD_ALIGNED
    kinematics = pin.forwardKinematics
    frame_placement = pin.updateFramePlacement
    frame_velocity = pin.getFrameVelocity
    frame_acceleration = pin.getFrameClassicalAcceleration
    rnea, gravity = pin.rnea, pin.computeGeneralizedGravity
    wall, cpu = time.perf_counter(), time.thread_time()
    for q, v in states:
        kinematics(model, data, q, v, v)
        _p = frame_placement(model, data, frame_id).translation
        _v = frame_velocity(model, data, frame_id, world).linear
        _a = frame_acceleration(model, data, frame_id, world).linear
        _tau = rnea(model, data, q, v, v)
        _g = gravity(model, data, q)
    n = len(states)
    return (time.thread_time() - cpu) / n, (time.perf_counter() - wall) / n


def bench_specs() -> list[RunSpec]:
    """The 49 runs of the bench grid: r_o = 0.2 m, every other paper gain on both axes."""
    from cbfsweep.pipeline.grids import PAPER_GAINS

    gains = PAPER_GAINS[::2]
    return [RunSpec(0.2, k1, k2) for k1 in gains for k2 in gains]


def batch_time(scenario: Scenario, robot: Robot) -> float:
    """CPU seconds per run-step of (d), on a fresh simulator."""
    simulator = Simulator(scenario, robot=robot)
    specs = bench_specs()
    cpu = time.thread_time()
    simulator.run_batch(specs)
    return (time.thread_time() - cpu) / (len(specs) * scenario.steps)


def run_time(simulator: Simulator) -> tuple[float, float]:
    """(CPU, wall) seconds of one run of :data:`SPEC`."""
    wall, cpu = time.perf_counter(), time.thread_time()
    run_batch = getattr(simulator, "run_batch", None)
    if run_batch is not None:
        run_batch([SPEC], share_nominal=False)
    else:  # a baseline from before the lockstep loop
        simulator.run(SPEC)
    return time.thread_time() - cpu, time.perf_counter() - wall


def per_call_us(robot: Robot, states: list[tuple[Array, Array]]) -> dict[str, float]:
    """Median µs of single Pinocchio calls repeated on one state."""
    model, data, frame_id = robot.model, robot.model.createData(), robot.frame_id
    q, v = states[len(states) // 2]
    world = pin.LOCAL_WORLD_ALIGNED
    pin.computeAllTerms(model, data, q, v)
    calls: dict[str, Callable[[], object]] = {
        "computeAllTerms": lambda: pin.computeAllTerms(model, data, q, v),
        "computeMinverse": lambda: pin.computeMinverse(model, data, q),
        "crba": lambda: pin.crba(model, data, q),
        "aba": lambda: pin.aba(model, data, q, v, v),
        "getFrameJacobian": lambda: pin.getFrameJacobian(model, data, frame_id, world),
    }
    out = {}
    for name, call in calls.items():
        times = timeit.repeat(call, number=5000, repeat=7, timer=time.thread_time)
        out[name] = statistics.median(times) / 5000 * 1e6
    return out


def load_simulate(path: Path) -> ModuleType:
    """Import another version of ``cbfsweep/core/simulate.py`` as a module of ``cbfsweep.core``
    (its relative imports resolve there; a file from before the layers needs its
    ``from .exceptions`` changed to ``from ..exceptions``)."""
    spec = importlib.util.spec_from_file_location("cbfsweep.core._baseline_simulate", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def kernel_step_us(reps: int) -> float:
    """The least over ``reps`` passes of the CPU µs per step of ``filtered_run`` over the runs
    of :data:`KERNEL_SPECS` (the compiled call alone: arrays built once, the kernel warm)."""
    from cbfsweep.core.compiled import run_inputs
    from cbfsweep.core.kernel.run import filtered_run

    simulator = Simulator(Scenario())
    runs = [run_inputs(simulator, spec) for spec in KERNEL_SPECS]
    for run in runs:
        filtered_run(*run)
    steps = sum(run.scene.feedforward.shape[0] for run in runs)
    passes = []
    for _ in range(reps):
        cpu = time.thread_time()
        for run in runs:
            filtered_run(*run)
        passes.append((time.thread_time() - cpu) / steps * 1e6)
    return min(passes)


def kernel_against(worktrees: list[Path], rounds: int, reps: int) -> None:
    """:func:`kernel_step_us` of this checkout and of each worktree, one fresh process each,
    ``rounds`` times in alternating order; medians and ratios to this checkout's."""
    sides = [Path(__file__).resolve().parent.parent, *worktrees]
    script = Path(__file__).resolve()
    times: dict[Path, list[float]] = {side: [] for side in sides}
    for r in range(rounds):
        for side in sides if r % 2 == 0 else sides[::-1]:
            env = {**os.environ, "PYTHONPATH": str(side), "OMP_NUM_THREADS": "1"}
            command = [sys.executable, str(script), "--kernel", "--reps", str(reps), "--quiet"]
            done = subprocess.run(command, env=env, cwd=side, capture_output=True, text=True)
            if done.returncode != 0:
                raise SystemExit(f"{side}: {done.stderr.strip().splitlines()[-1]}")
            times[side].append(float(done.stdout.split()[0]))
        print(f"round {r}: " + ", ".join(f"{times[s][-1]:.3f}" for s in sides), flush=True)
    print(f"\nCPU µs per kernel step, {len(KERNEL_SPECS)} paper runs, {rounds} rounds (ABBA)")
    for side in sides:
        ratio = statistics.median(a / b for a, b in zip(times[side], times[sides[0]], strict=True))
        print(f"  {side}: median {statistics.median(times[side]):.3f}, ratio {ratio:.3f}")
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")


def describe_machine() -> str:
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    import clarabel

    return (
        f"{cpu}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; "
        f"Python {platform.python_version()}, pin {pin.__version__}, numpy {np.__version__}, "
        f"qpsolvers {qpsolvers.__version__}, clarabel {clarabel.__version__}"
    )


def median_us(values: list[float]) -> str:
    return f"{statistics.median(values) * 1e6:7.2f} (min {min(values) * 1e6:6.2f})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=9, help="repetitions of (a) and (c)")
    parser.add_argument("--solver-reps", type=int, default=3, help="repetitions of (b)")
    parser.add_argument("--batch-reps", type=int, default=3, help="repetitions of (d)")
    parser.add_argument("--baseline", type=Path, help="another simulate.py to time against")
    parser.add_argument("--kernel", action="store_true", help="only the kernel's step")
    parser.add_argument("--kernel-against", help="worktrees to time the kernel's step against")
    parser.add_argument("--rounds", type=int, default=6, help="rounds of --kernel-against")
    parser.add_argument("--quiet", action="store_true", help="--kernel: the figure alone")
    args = parser.parse_args(argv)
    if args.kernel_against:
        kernel_against([Path(p) for p in args.kernel_against.split(",")], args.rounds, args.reps)
        return 0
    if args.kernel:
        us = kernel_step_us(args.reps)
        print(f"{us:.3f}" if args.quiet else f"kernel step: {us:.3f} µs CPU (least of {args.reps})")
        return 0

    print(f"machine: {describe_machine()}")
    scenario = Scenario()
    robot = Robot(scenario)
    steps = scenario.steps
    default = Simulator(scenario, robot=robot)
    solvers = ["clarabel", *(s for s in OTHER_SOLVERS if s in qpsolvers.available_solvers)]
    backends = {name: Simulator(scenario, name, robot) for name in solvers}
    baseline = None
    if args.baseline is not None:
        baseline = load_simulate(args.baseline).Simulator(scenario, robot=robot)
    states = run_states(robot)
    assert len(states) == steps
    # warm-up: caches, the lazily built reference, the first solver calls
    run_time(default)
    pinocchio_floor(robot, states)
    for simulator in [*backends.values(), *([baseline] if baseline else [])]:
        simulator.run(SPEC)

    floor, step, wall_run, old_step, batch = [], [], [], [], []
    solver_step: dict[str, list[float]] = {name: [] for name in solvers}
    solver_ratio: dict[str, list[float]] = {name: [] for name in solvers}
    for rep in range(args.reps):
        floor.append(pinocchio_floor(robot, states)[0])
        cpu, wall = run_time(default)
        step.append(cpu / steps)
        wall_run.append(wall)
        if baseline is not None:
            old_step.append(run_time(baseline)[0] / steps)
        if rep < args.batch_reps:
            batch.append(batch_time(scenario, robot))
        if rep < args.solver_reps:
            for name, simulator in backends.items():
                s = run_time(simulator)[0] / steps
                solver_step[name].append(s)
                solver_ratio[name].append(s / step[-1])
    ratio = [a / c for a, c in zip(step, floor, strict=True)]
    overhead = [a - c for a, c in zip(step, floor, strict=True)]

    print(f"\nCPU µs per control step, median (min) of {args.reps} interleaved repetitions")
    print(f"  (a) default run alone, closed form   {median_us(step)}")
    print(f"  (d) 49 runs through run_batch, per run   {median_us(batch)}")
    print(f"  (c) Pinocchio calls alone (floor)    {median_us(floor)}")
    print(f"      the rest of the loop, (a) - (c)  {median_us(overhead)}")
    for name in solvers:
        label = "(b) " if name == "clarabel" else "    "
        print(f"  {label}--solver {name:<24s} {median_us(solver_step[name])}")
    if baseline is not None:
        print(f"      baseline {args.baseline}: {median_us(old_step)}")

    print("\nratios (taken within a repetition, then the median)")
    a_c = statistics.median(ratio)
    verdict = "meets" if a_c <= TARGET_STEP_RATIO else "misses"
    print(f"  (a)/(c)        {a_c:6.2f}   target <= {TARGET_STEP_RATIO:g}: {verdict}")
    for name in solvers:
        label = "(b)/(a)" if name == "clarabel" else f"{name}/(a)"
        print(f"  {label:<14s} {statistics.median(solver_ratio[name]):6.2f}")
    print(f"  (d)/(c)        {statistics.median(batch) / statistics.median(floor):6.2f}")
    if baseline is not None:
        speed_up = statistics.median(o / a for o, a in zip(old_step, step, strict=True))
        print(f"  baseline/(a)   {speed_up:6.2f}")
        n = len(batch)
        gain = statistics.median(o / d for o, d in zip(old_step[:n], batch, strict=True))
        print(f"  baseline/(d)   {gain:6.2f}")

    run_cpu = [a * steps for a in step]
    verdict = "meets" if statistics.median(wall_run) < TARGET_RUN_S else "misses"
    print(
        f"\none {scenario.t_end:g} s run ({steps} steps): wall {statistics.median(wall_run):.3f} s "
        f"(min {min(wall_run):.3f}), CPU {statistics.median(run_cpu):.3f} s "
        f"(min {min(run_cpu):.3f})   target < {TARGET_RUN_S:g} s: {verdict}"
    )
    print("\nsingle Pinocchio calls repeated on one state, median CPU µs")
    for name, value in per_call_us(robot, states).items():
        print(f"  {name:<18s} {value:5.2f}")
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
