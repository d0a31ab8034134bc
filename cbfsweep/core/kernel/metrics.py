"""A filtered run's metrics, accumulated step by step inside the compiled run (:mod:`.run`).

The slots of ``RunOutputs.stats`` (float64, shape (:data:`N_STATS`,)), each what
:meth:`cbfsweep.core.simulate.Simulator._metrics` computes from the whole trace, here summed or
minimised while the run goes (sums in step order, so within rounding of numpy's pairwise sums):

    EFFORT     Σ_k Σ_i |τ_i|                (× dt: ctrl_effort) [N·m]
    EFFORT_DYN Σ_k Σ_i |τ_i − G_i(q)|       (× dt: ctrl_effort_dyn) [N·m]
    TRACK_SEP  Σ_k |p_ee − p_d|             (× dt: track_sep) [m]
    MIN_H      min_k min_pairs h            [m²]
    ACTIVE     steps with status ACTIVE;  FAILED: steps with status FAILED
    FIRST_FAILURE, FIRST_WAKE, LAST_WAKE: steps (−1: none); a step wakes when some b < 0
    MAX_VELOCITY, MAX_EFFORT: max_k,i |v_i| / v_max,i and |τ_i| / τ_max,i (−inf: none)

``ee_distance`` (obstacles,) keeps min_k |p_ee − c_j| and ``clearance`` (pairs,) keeps
min_k |p_i − c_j| − r_i − r_j, both over the steps and the state after the last; NaN values
are skipped as numpy's ``nanmin`` skips them. ``cbfsweep.core.compiled.run_result`` turns
them into the simulator's :class:`~cbfsweep.core.metrics.Metrics`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from .jit import JIT

Array = npt.NDArray[np.float64]

EFFORT, EFFORT_DYN, TRACK_SEP, MIN_H = 0, 1, 2, 3
ACTIVE, FAILED, FIRST_FAILURE, FIRST_WAKE, LAST_WAKE = 4, 5, 6, 7, 8
MAX_VELOCITY, MAX_EFFORT = 9, 10
N_STATS = 11


@njit(inline="always", **JIT)
def reset_stats(stats: Array, ee_distance: Array, clearance: Array) -> None:
    """Every accumulator at its start: sums 0, minima +inf, maxima −inf, steps −1.

    Args:
        stats: Shape (:data:`N_STATS`,). ee_distance: (obstacles,) [m]. clearance: (pairs,) [m].
    """
    for s in range(stats.shape[0]):
        stats[s] = 0.0
    stats[MIN_H] = np.inf
    stats[FIRST_FAILURE], stats[FIRST_WAKE], stats[LAST_WAKE] = -1.0, -1.0, -1.0
    stats[MAX_VELOCITY], stats[MAX_EFFORT] = -np.inf, -np.inf
    for j in range(ee_distance.shape[0]):
        ee_distance[j] = np.inf
    for k in range(clearance.shape[0]):
        clearance[k] = np.inf


@njit(inline="always", **JIT)
def distances_update(
    dd: Array, rsum: Array, n_bodies: int, ee_distance: Array, clearance: Array
) -> None:
    """ee_distance_j ← min(ee_distance_j, √dd_(j, body 0)) and
    clearance_k ← min(clearance_k, √dd_k − (r_i + r_j)) (NaN skipped).

    Args:
        dd: |p_i − c_j|² of every pair k = j·n_bodies + i [m²], shape (pairs,).
        rsum: r_i + r_j [m], shape (pairs,). n_bodies: Body spheres (body 0: the end effector).
        ee_distance: Shape (obstacles,) [m]. clearance: Shape (pairs,) [m].
    """
    for k in range(dd.shape[0]):
        dist = np.sqrt(dd[k])
        if k % n_bodies == 0 and dist < ee_distance[k // n_bodies]:
            ee_distance[k // n_bodies] = dist
        gap = dist - rsum[k]
        if gap < clearance[k]:
            clearance[k] = gap


@njit(inline="always", **JIT)
def stats_update(
    k: int,
    v: Array,
    tau: Array,
    gravity: Array,
    p: Array,
    p_d: Array,
    h: Array,
    status: int,
    woke: bool,
    velocity_limit: Array,
    effort_limit: Array,
    stats: Array,
) -> float:
    """Add step k to the accumulators of :data:`N_STATS` (see the module docstring).

    Args:
        k: The step. v: Joint velocities [rad/s], (nv,). tau: Applied torque [N·m], (nv,).
        gravity: G(q) [N·m], (nv,). p: End-effector sphere centre [m], (3,).
        p_d: Its desired position at step k [m], (3,). h: Every pair's h [m²], (pairs,).
        status: The filter's QpStatus. woke: Some b < 0 at this step.
        velocity_limit, effort_limit: URDF limits [rad/s], [N·m], (nv,).
        stats: Shape (:data:`N_STATS`,).

    Returns:
        min over pairs of h [m²] (NaN if any h is NaN, as numpy's ``min``).
    """
    effort, effort_dyn = 0.0, 0.0
    for i in range(v.shape[0]):
        effort += abs(tau[i])
        effort_dyn += abs(tau[i] - gravity[i])
        ratio = abs(v[i]) / velocity_limit[i]
        if ratio > stats[MAX_VELOCITY]:
            stats[MAX_VELOCITY] = ratio
        ratio = abs(tau[i]) / effort_limit[i]
        if ratio > stats[MAX_EFFORT]:
            stats[MAX_EFFORT] = ratio
    stats[EFFORT] += effort
    stats[EFFORT_DYN] += effort_dyn
    e0, e1, e2 = p[0] - p_d[0], p[1] - p_d[1], p[2] - p_d[2]
    stats[TRACK_SEP] += np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    h_min = h[0]
    for r in range(1, h.shape[0]):
        if h[r] < h_min or np.isnan(h[r]):
            h_min = h[r]
    if h_min < stats[MIN_H]:
        stats[MIN_H] = h_min
    if status == 1:
        stats[ACTIVE] += 1.0
    elif status == 2:
        stats[FAILED] += 1.0
        if stats[FIRST_FAILURE] < 0.0:
            stats[FIRST_FAILURE] = k
    if woke:
        if stats[FIRST_WAKE] < 0.0:
            stats[FIRST_WAKE] = k
        stats[LAST_WAKE] = k
    return h_min


__all__ = [
    "ACTIVE",
    "EFFORT",
    "EFFORT_DYN",
    "FAILED",
    "FIRST_FAILURE",
    "FIRST_WAKE",
    "LAST_WAKE",
    "MAX_EFFORT",
    "MAX_VELOCITY",
    "MIN_H",
    "N_STATS",
    "TRACK_SEP",
    "distances_update",
    "reset_stats",
    "stats_update",
]
