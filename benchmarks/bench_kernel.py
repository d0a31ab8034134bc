"""Cost of the compiled kernel's pieces per state, against Pinocchio's Python calls.

Run with ``.venv/bin/python benchmarks/bench_kernel.py [--robot ur10] [--states 2000]``.
It measures, for one robot (its tool frame, and with ``--bodies arm``, the default, its
whole-arm sphere frames, as the simulator builds them):

(a) compile time: a fresh process with an empty numba cache (``NUMBA_CACHE_DIR`` a new
    temporary folder) importing the kernel and calling ``state_terms`` once, then a second
    process loading what the first cached;
(b) µs per state of each kernel piece, called from a compiled loop over the states (what a
    compiled run pays): the joint poses and body inertias, frame positions, one frame
    Jacobian, one drift J̇v, CRBA, RNEA for C v + G, Cholesky, and ``state_terms`` (all of
    them for every frame); also ``state_terms`` called once per state from Python;
(c) µs per state of the Pinocchio calls that give the same quantities from Python (each
    timed alone, results copied out as the simulator copies them);
(d) µs per step of ``tracking_run`` (one computed-torque run of the paper's UR10 scenario,
    filter off, in one compiled call) beside the reference loop's run of the same scenario
    with the filter off (``reference.reference_run``, which also computes every step's
    barrier kinematics);
(e) µs per step of ``filtered_run`` (one whole filtered run in one compiled call,
    ``kernel/run.py``) for the paper cell (r_o = 0.2 m, κ1 = κ2 = 10) and a whole-arm run
    (bodies = "arm", r_o = 0.6 m, κ1 = 15, κ2 = 5), beside the same run in the
    reference loop (``reference.reference_run``, without the metrics).
    ``--only-filtered`` runs (e) alone.

Times are this thread's CPU time (``time.thread_time``), the median of 5 repetitions. The
figures go to docs/performance.md by hand.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin
from numba import njit

from cbfsweep.core.body_frames import body_frames
from cbfsweep.core.compiled import run_inputs
from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.core.kernel import ChainModel, FrameSet, Workspace, chain_model, frame_set, workspace
from cbfsweep.core.kernel.dynamics import cholesky, crba, pose_terms, rnea_forces
from cbfsweep.core.kernel.kinematics import (
    frame_classical_acceleration,
    frame_jacobian,
    frame_positions,
    joint_motions,
)
from cbfsweep.core.kernel.run import filtered_run
from cbfsweep.core.kernel.terms import state_terms
from cbfsweep.core.kernel.tracking import tracking_run
from cbfsweep.core.reference import reference_run
from cbfsweep.core.robot import Robot
from cbfsweep.core.simulate import Simulator

TOOLS = {"ur10": "tool0", "ur5": "tool0", "panda": "panda_hand"}
Q0 = {"panda": (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, 0.0, 0.0)}

_COMPILE = """
import time
t0 = time.perf_counter()
import numpy as np
from cbfsweep.core.kernel import chain_model, frame_set, workspace
from cbfsweep.core.kernel.terms import state_terms
from cbfsweep.core.kernel.tracking import tracking_run
from cbfsweep.core.robot import Robot
from cbfsweep.core.simulate import Simulator
from cbfsweep.core.config import Scenario
robot = Robot(Scenario())
chain = chain_model(robot.model)
frames = frame_set(robot.model, [robot.frame_id])
ws = workspace(chain, frames)
t1 = time.perf_counter()
state_terms(chain, frames, np.zeros(6), np.zeros(6), ws)
print(t1 - t0, time.perf_counter() - t1)
"""


def compile_times() -> tuple[float, float]:
    """Seconds of the first ``state_terms`` call: with an empty cache, then from the cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "OMP_NUM_THREADS": "1"}
        out = []
        for _ in range(2):
            done = subprocess.run(
                [sys.executable, "-c", _COMPILE], env=env, capture_output=True, text=True
            )
            done.check_returncode()
            out.append(float(done.stdout.split()[1]))
    return out[0], out[1]


def _piece_loop(piece: Callable[..., None]) -> Callable[..., float]:
    """A compiled loop over the states that calls ``piece(chain, frames, q, v, ws)`` once each
    (one loop per piece, so each is optimised alone, as it is where the kernel inlines it)."""

    @njit(cache=False)
    def loop(chain: ChainModel, frames: FrameSet, Q: np.ndarray, V: np.ndarray,
             ws: Workspace) -> float:  # fmt: skip
        total = 0.0
        for s in range(Q.shape[0]):
            piece(chain, frames, Q[s], V[s], ws)
            total += ws.M[0, 0] + ws.nle[0]
        return total

    return loop


@njit(inline="always")
def _poses(chain, frames, q, v, ws):  # type: ignore[no-untyped-def]
    pose_terms(chain, q, ws)


@njit(inline="always")
def _positions(chain, frames, q, v, ws):  # type: ignore[no-untyped-def]
    frame_positions(frames, ws.R, ws.p, ws.frame_p)


@njit(inline="always")
def _jacobian(chain, frames, q, v, ws):  # type: ignore[no-untyped-def]
    last = frames.joint.shape[0] - 1
    frame_jacobian(chain, frames, last, ws.S, ws.frame_p, ws.J[last])


@njit(inline="always")
def _drift(chain, frames, q, v, ws):  # type: ignore[no-untyped-def]
    last = frames.joint.shape[0] - 1
    joint_motions(chain, ws.S, v, ws.zeros, False, ws.vel, ws.acc)
    frame_classical_acceleration(frames, last, ws.vel, ws.acc, ws.frame_p, ws.drift[last])


@njit(inline="always")
def _crba(chain, frames, q, v, ws):  # type: ignore[no-untyped-def]
    crba(chain, ws, ws.M)


@njit(inline="always")
def _rnea(chain, frames, q, v, ws):  # type: ignore[no-untyped-def]
    joint_motions(chain, ws.S, v, ws.zeros, True, ws.vel, ws.acc)
    rnea_forces(chain, ws, ws.zeros, ws.nle)


@njit(inline="always")
def _cholesky(chain, frames, q, v, ws):  # type: ignore[no-untyped-def]
    cholesky(ws.M, ws.L)


@njit(inline="always")
def _state_terms(chain, frames, q, v, ws):  # type: ignore[no-untyped-def]
    state_terms(chain, frames, q, v, ws)


PIECES = (
    ("joint poses, subspaces, body inertias", _poses),
    ("frame positions (all frames)", _positions),
    ("one frame Jacobian", _jacobian),
    ("one drift J̇v (body motions + point)", _drift),
    ("CRBA M(q)", _crba),
    ("RNEA C v + G", _rnea),
    ("Cholesky of M", _cholesky),
    ("state_terms (everything, all frames)", _state_terms),
)


def median_us(fn: Callable[[], object], count: int, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.thread_time()
        fn()
        times.append((time.thread_time() - t0) / count * 1e6)
    return statistics.median(times)


def filtered_runs() -> None:
    """(e): the compiled filtered run against the simulator's, µs per simulated step."""
    print("(e) one filtered run (12 000 steps), µs per step")
    cases = (("paper cell, end effector", Scenario(), RunSpec(0.2, 10.0, 10.0)),
             ("whole arm", Scenario(bodies="arm"), RunSpec(0.6, 15.0, 5.0)))  # fmt: skip
    for label, scenario, spec in cases:
        sim = Simulator(scenario)
        obstacles = sim.obstacles(spec.r_o)
        run = run_inputs(sim, spec, obstacles)
        steps = run.out.H.shape[0]
        filtered_run(*run)
        compiled = median_us(lambda run=run: filtered_run(*run), steps)
        args = (sim.plant, obstacles, spec.k1, spec.k2)
        reference = median_us(lambda args=args: reference_run(*args), steps, 3)
        print(f"    {label:<26} filtered_run {compiled:7.3f}   reference_run "
              f"{reference:7.2f}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="ur10", choices=sorted(TOOLS))
    parser.add_argument("--states", type=int, default=2000)
    parser.add_argument("--bodies", default="arm", choices=("ee", "arm"), help="frames")
    parser.add_argument("--no-compile", action="store_true", help="skip (a)")
    parser.add_argument("--only-filtered", action="store_true", help="run (e) alone")
    args = parser.parse_args()
    if args.only_filtered:
        filtered_runs()
        return

    kwargs = {"q0": Q0[args.robot]} if args.robot in Q0 else {}
    scenario = Scenario(robot=args.robot, frame=TOOLS[args.robot], bodies=args.bodies, **kwargs)
    robot = Robot(scenario)
    ids = [b.frame_id for b in body_frames(robot, scenario)]
    model, data = robot.model, robot.data  # after body_frames: adding frames renews data
    chain = chain_model(model)
    frames = frame_set(model, ids)
    ws = workspace(chain, frames)
    rng = np.random.default_rng(0)
    n = model.nv
    Q = rng.uniform(-np.pi, np.pi, (args.states, n))
    V = rng.uniform(-2.0, 2.0, (args.states, n))
    print(f"{args.robot}: n = {n} joints, {len(ids)} frames, {args.states} states")

    if not args.no_compile:
        cold, warm = compile_times()
        print(f"(a) first state_terms call: {cold:.2f} s with an empty cache, {warm:.2f} s cached")

    print("(b) kernel, µs per state, from a compiled loop")
    for label, piece in PIECES:
        state_terms(chain, frames, Q[0], V[0], ws)
        loop = _piece_loop(piece)
        loop(chain, frames, Q[:2], V[:2], ws)
        us = median_us(lambda loop=loop: loop(chain, frames, Q, V, ws), args.states)
        print(f"    {label:<40} {us:7.3f}")

    def python_calls() -> None:
        for q, v in zip(Q, V, strict=True):
            state_terms(chain, frames, q, v, ws)

    print(f"    {'state_terms, one Python call per state':<40} "
          f"{median_us(python_calls, args.states):7.3f}")  # fmt: skip

    fid = ids[-1]
    zero = np.zeros(n)
    lwa = pin.LOCAL_WORLD_ALIGNED
    calls: dict[str, Callable[[np.ndarray, np.ndarray], object]] = {
        "framesForwardKinematics + oMf copies": lambda q, v: (
            pin.framesForwardKinematics(model, data, q),
            [np.array(data.oMf[f].translation) for f in ids],
        ),
        "computeFrameJacobian (one frame)": lambda q, v: np.array(
            pin.computeFrameJacobian(model, data, q, fid, lwa)
        ),
        "forwardKinematics(q, v, 0) + drift": lambda q, v: (
            pin.forwardKinematics(model, data, q, v, zero),
            pin.updateFramePlacement(model, data, fid),
            np.array(pin.getFrameClassicalAcceleration(model, data, fid, lwa).linear),
        ),
        "crba": lambda q, v: np.array(pin.crba(model, data, q)),
        "nonLinearEffects": lambda q, v: np.array(pin.nonLinearEffects(model, data, q, v)),
        "computeMinverse": lambda q, v: np.array(pin.computeMinverse(model, data, q)),
    }
    print("(c) Pinocchio from Python, µs per state")
    for label, call in calls.items():

        def run(call: Callable[[np.ndarray, np.ndarray], object] = call) -> None:
            for q, v in zip(Q, V, strict=True):
                call(q, v)

        print(f"    {label:<40} {median_us(run, args.states):7.3f}")

    paper = Simulator(Scenario())
    plant, paper_obstacles = paper.plant, paper.obstacles(0.2)
    chain = chain_model(plant.model)
    frames = frame_set(plant.model, [plant.frame_ids[0]])
    steps, nv = plant.steps, plant.nv
    logs = [np.empty((steps, nv)) for _ in range(4)]
    run_args = (
        chain, chain, frames, plant.q0, plant.feedforward, plant.kp, plant.kd, plant.dt,
        workspace(chain, frames), workspace(chain, frames), *logs, np.empty((steps + 1, 3)),
        np.empty(nv), np.empty(nv),
    )  # fmt: skip
    tracking_run(*run_args)
    print(f"(d) one run of the paper's scenario ({steps} steps), µs per step")
    compiled = median_us(lambda: tracking_run(*run_args), steps)
    print(f"    {'tracking_run (compiled)':<40} {compiled:7.3f}")

    def filter_off() -> None:
        reference_run(plant, paper_obstacles, 1.0, 1.0, filter_on=False)

    print(f"    {'reference_run, filter off (Pinocchio)':<40} "
          f"{median_us(filter_off, steps, repeats=3):7.3f}")  # fmt: skip
    filtered_runs()


if __name__ == "__main__":
    main()
