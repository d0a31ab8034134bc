"""Damped least-squares IK on Pinocchio: a Cartesian motion's joint path, built once per run.

Each target is the tool frame's origin p* [m] in the world, and optionally its orientation R*.
From a seed q, every iteration takes the error e = p* − p(q) (with an orientation,
e = (p* − p(q), log₃(R* R(q)ᵀ)), world axes), the world-aligned frame Jacobian J (3×nv or
6×nv), and the step

    Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e,   λ = :data:`DAMPING`,

scaled down to at most :data:`MAX_STEP` rad, then q ← clip(q + Δq) to the URDF position limits,
until |e_p| ≤ :data:`POSITION_TOL` and |e_R| ≤ :data:`ORIENTATION_TOL` or
:data:`MAX_ITERATIONS` iterations. :func:`cartesian_path` solves the points in order, each
from the last solution (warm start, from ``q0`` for the first point), with points in between
on the straight line (orientations slerped) at most :data:`SPACING` m and
:data:`ANGLE_SPACING` rad apart, and joins the solutions by the waypoint rule
(:func:`cbfsweep.core.knot_path.waypoint_path`) at times linear along each segment.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..exceptions import ConfigError
from .config import Scenario
from .knot_path import KnotPath, waypoint_path
from .robot import Robot

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]

DAMPING = 1e-2  # λ [m]
MAX_STEP = 0.3  # rad, largest |Δq| of one iteration
MAX_ITERATIONS = 200
POSITION_TOL = 1e-4  # m
ORIENTATION_TOL = 1e-3  # rad
SPACING = 0.05  # m between the IK's points along a segment
ANGLE_SPACING = 0.1  # rad between them when the orientation turns


def solve_ik(
    robot: Robot, p_target: Array, R_target: Array | None, q_seed: Array
) -> tuple[Array, float, float]:
    """The DLS iteration of the module docstring from ``q_seed`` (nq,) [rad].

    Args:
        robot: Its model, data and tool frame (``frame_id``).
        p_target: Tool-frame origin [m], shape (3,).
        R_target: Tool-frame rotation, shape (3, 3), or None (position only).
        q_seed: Start [rad], shape (nq,).

    Returns:
        (q, |e_p| [m], |e_R| [rad]) at the last iterate (|e_R| = 0 without R_target).
    """
    model, data, frame = robot.model, robot.data, robot.frame_id
    lower, upper = model.lowerPositionLimit, model.upperPositionLimit
    rows = 3 if R_target is None else 6
    damping = DAMPING * DAMPING * np.eye(rows)
    q = np.clip(np.array(q_seed, dtype=float), lower, upper)
    err_p, err_r = math.inf, 0.0
    for _ in range(MAX_ITERATIONS + 1):
        pin.framesForwardKinematics(model, data, q)
        placement = data.oMf[frame]
        e = p_target - placement.translation
        err_p = float(np.linalg.norm(e))
        if R_target is not None:
            e_r = pin.log3(R_target @ placement.rotation.T)
            err_r = float(np.linalg.norm(e_r))
            e = np.concatenate([e, e_r])
        if err_p <= POSITION_TOL and err_r <= ORIENTATION_TOL:
            break
        J = pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)
        J = J.reshape(6, -1)[:rows]
        dq = J.T @ np.linalg.solve(J @ J.T + damping, e)
        norm = float(np.linalg.norm(dq))
        if norm > MAX_STEP:
            dq *= MAX_STEP / norm
        q = np.clip(q + dq, lower, upper)
    return q, err_p, err_r


def _targets(scenario: Scenario) -> tuple[Array, Array, list[Array | None], list[int]]:
    """(times (M,), positions (M, 3), rotations, index of each given point among the M)."""
    spec = scenario.motion
    t, points = np.asarray(spec.t) * spec.time_scale, np.asarray(spec.points, dtype=float)
    rotations = [pin.rpy.rpyToMatrix(*r) for r in spec.rpy] if spec.rpy else None
    times, positions, turns, given = [t[:1]], [points[:1]], [], [0]
    out_r: list[Array | None] = [rotations[0] if rotations else None]
    for i in range(len(t) - 1):
        angle = 0.0
        if rotations:
            turn = pin.log3(rotations[i].T @ rotations[i + 1])
            angle = float(np.linalg.norm(turn))
            turns.append(turn)
        length = float(np.linalg.norm(points[i + 1] - points[i]))
        n = max(1, math.ceil(length / SPACING), math.ceil(angle / ANGLE_SPACING))
        s = np.arange(1, n + 1) / n
        times.append(t[i] + s * (t[i + 1] - t[i]))
        positions.append(points[i] + s[:, None] * (points[i + 1] - points[i]))
        for x in s:
            out_r.append(rotations[i] @ pin.exp3(x * turns[-1]) if rotations else None)
        given.append(given[-1] + n)
    return np.concatenate(times), np.concatenate(positions), out_r, given


def cartesian_path(scenario: Scenario, robot: Robot) -> tuple[KnotPath, float]:
    """The joint path of a Cartesian motion (the module docstring) and the IK's wall time [s].

    Raises:
        ConfigError: A point, or a point between two, that the IK cannot reach within
            :data:`POSITION_TOL` / :data:`ORIENTATION_TOL` (one line naming it and the
            residual).
    """
    started = time.perf_counter()
    times, positions, rotations, given = _targets(scenario)
    q = np.asarray(scenario.q0, dtype=float)
    solutions = []
    for m in range(len(times)):
        q, err_p, err_r = solve_ik(robot, positions[m], rotations[m], q)
        if err_p > POSITION_TOL or err_r > ORIENTATION_TOL:
            point = ", ".join(f"{x:.4g}" for x in positions[m])
            if m in given:
                where = f"point {given.index(m)} ([{point}] m at t = {times[m]:g} s)"
            else:
                i = int(np.searchsorted(given, m)) - 1
                where = f"the line from point {i} to {i + 1}, at [{point}] m (t = {times[m]:g} s),"
            residual, tolerance = f"{err_p:.3g} m", f"{POSITION_TOL:g} m"
            if rotations[m] is not None:
                residual += f", {err_r:.3g} rad"
                tolerance += f", {ORIENTATION_TOL:g} rad"
            raise ConfigError(
                f"cartesian motion: {where} is out of reach: the IK's residual is {residual} "
                f"(tolerance {tolerance})"
            )
        solutions.append(q)
    seconds = time.perf_counter() - started
    logger.debug("cartesian motion: %d IK points in %.3f s", len(times), seconds)
    return waypoint_path(times, np.array(solutions)), seconds


__all__ = ["cartesian_path", "solve_ik"]
