"""Compiled mesh clearance: the signed distance of triangle soups to spheres over a path.

The soups are the protected links' collision triangles, each in its joint's frame
(:class:`MeshSoups`, built by :class:`cbfsweep.core.meshes.MeshClearance`). The value of a
(sample, obstacle, joint) triple is ``min over the joint's triangles T of dist(x, T) − r``,
x the obstacle's centre in the joint's frame and r its radius: the signed distance of
:mod:`cbfsweep.core.meshes`. :func:`path_minimum` gives its minimum over every sample of a
path, every obstacle and every joint, exactly, by branch and bound on three lower bounds:

- cover balls: every point of a joint's triangles lies in one of the balls on that joint, so
  ``min_b |C_b(q) − c| − r_b − r`` over them is below the triple's value
  (:func:`ball_bounds`, lowered by :data:`BOUND_MARGIN`);
- motion: between two samples a ball centre of joint k moves at most
  ``Σ_i |Δq_i| L[k, i]`` (:func:`levers`) and the obstacle's centre ``|Δc|``, and the
  ball bound by no more than their sum; so the ball bounds of every :data:`HEAD_STRIDE`-th
  sample (the heads) bound all samples without their forward kinematics
  (:func:`near_samples`);
- boxes: a triangle, or a leaf of neighbouring triangles, is no nearer than its
  axis-aligned box (:func:`soup_distance`).

The lowest head bound's triple gets its exact value, an upper bound of the minimum; the
samples the motion bound does not rule out get their ball bounds; their triples below the
smallest value found get their exact value in increasing order of bound, until a bound is not
below it (:func:`path_minimum`).

Shapes: n samples, nq joints (kernel joint k is Pinocchio joint k + 1, :mod:`.model`),
m obstacles, B cover balls, L leaves, T triangles; lengths in m.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from numba import njit

from .jit import ALLOCATING, JIT
from .kinematics import joint_placements
from .model import REVOLUTE, ChainModel

Array = npt.NDArray[np.float64]
Index = npt.NDArray[np.int64]
Mask = npt.NDArray[np.bool_]

#: [m] subtracted from every cover-ball bound. The cover is proven to 1e-12 m
#: (``triangle_distance.uncovered_triangles``), and the bounds and the exact values are
#: computed on the same poses, so 1e-9 m keeps each bound below its triple's value whatever
#: the rounding.
BOUND_MARGIN = 1e-9

#: Samples per head of :func:`path_minimum`: only the cost depends on it (docs/performance.md
#: gives it for 1 and 32).
HEAD_STRIDE = 32


class MeshSoups(NamedTuple):
    """The cover balls and triangle soups of the protected links, per kernel joint.

    A joint's triangles are grouped in leaves of neighbouring triangles; each triangle and
    each leaf has an axis-aligned box (joint frame) that holds it.

    Attributes:
        ball_joint: Kernel joint of each cover ball, shape (B,), int64.
        ball_offset: Its centre in the joint's frame [m], shape (B, 3).
        ball_radius: Its radius [m], shape (B,).
        joint_leaves: Joint k's leaves are ``joint_leaves[k]:joint_leaves[k + 1]``, shape
            (nq + 1,), int64 (an empty range: no geometry on joint k).
        leaf_start: Leaf i's triangles are ``leaf_start[i]:leaf_start[i + 1]``, shape (L + 1,).
        leaf_low, leaf_high: Corners of each leaf's box [m], shapes (L, 3).
        triangles: Every triangle, corners in its joint's frame [m], shape (T, 3, 3).
        low, high: Corners of each triangle's box [m], shapes (T, 3).
        geometry: Index of the collision geometry each triangle belongs to, shape (T,), int64.
        geometries: Number of collision geometries on each joint, shape (nq,), int64.
    """

    ball_joint: Index
    ball_offset: Array
    ball_radius: Array
    joint_leaves: Index
    leaf_start: Index
    leaf_low: Array
    leaf_high: Array
    triangles: Array
    low: Array
    high: Array
    geometry: Index
    geometries: Index


class MeshWork(NamedTuple):
    """The arrays :func:`path_minimum` writes, for n samples, m obstacles, nq joints and
    H = ⌈n / stride⌉ heads (:func:`mesh_work`).

    Attributes:
        R, p: One sample's joint poses, shapes (nq, 3, 3), (nq, 3) [m].
        bounds: One sample's ball bounds, shape (m, nq) [m].
        L: The motion levers (:func:`levers`), shape (nq, nq).
        heads: The heads' ball bounds, shape (H, m, nq) [m].
        near: Samples the heads do not rule out, shape (n,), bool.
        kept: Kept triples, flat (s · m + j) · nq + k, shape (n · m · nq,), int64.
        kept_bound: Their ball bounds [m], shape (n · m · nq,).
    """

    R: Array
    p: Array
    bounds: Array
    L: Array
    heads: Array
    near: Mask
    kept: Index
    kept_bound: Array


def mesh_work(n: int, m: int, nq: int, stride: int) -> MeshWork:
    """Fresh :class:`MeshWork` arrays (contents undefined) for ``stride`` ≥ 1."""
    size = n * m * nq
    return MeshWork(
        R=np.empty((nq, 3, 3)),
        p=np.empty((nq, 3)),
        bounds=np.empty((m, nq)),
        L=np.empty((nq, nq)),
        heads=np.empty(((n + stride - 1) // stride, m, nq)),
        near=np.empty(n, dtype=np.bool_),
        kept=np.empty(size, dtype=np.int64),
        kept_bound=np.empty(size),
    )


@njit(inline="always", **JIT)
def box_gap2(p0: float, p1: float, p2: float, low: Array, high: Array) -> float:
    """Squared distance [m²] from point p to the axis-aligned box [low, high] (shapes (3,))."""
    g0 = max(low[0] - p0, p0 - high[0], 0.0)
    g1 = max(low[1] - p1, p1 - high[1], 0.0)
    g2 = max(low[2] - p2, p2 - high[2], 0.0)
    return g0 * g0 + g1 * g1 + g2 * g2


@njit(inline="always", **JIT)
def point_triangle_distance(p0: float, p1: float, p2: float, tri: Array) -> float:
    """Distance [m] from point p to the closest point of the filled triangle ``tri`` (3, 3).

    Ericson's closest-point regions (Real-Time Collision Detection, §5.1.5), in the order and
    with the arithmetic of ``triangle_distance._closest_points``: vertex a, b, c, edge ab, ac,
    bc, face; a zero denominator (a degenerate triangle) gives parameter 0.
    """
    a0, a1, a2 = tri[0, 0], tri[0, 1], tri[0, 2]
    ab0, ab1, ab2 = tri[1, 0] - a0, tri[1, 1] - a1, tri[1, 2] - a2
    ac0, ac1, ac2 = tri[2, 0] - a0, tri[2, 1] - a1, tri[2, 2] - a2
    x0, x1, x2 = p0 - a0, p1 - a1, p2 - a2
    d1 = ab0 * x0 + ab1 * x1 + ab2 * x2
    d2 = ac0 * x0 + ac1 * x1 + ac2 * x2
    x0, x1, x2 = p0 - tri[1, 0], p1 - tri[1, 1], p2 - tri[1, 2]
    d3 = ab0 * x0 + ab1 * x1 + ab2 * x2
    d4 = ac0 * x0 + ac1 * x1 + ac2 * x2
    x0, x1, x2 = p0 - tri[2, 0], p1 - tri[2, 1], p2 - tri[2, 2]
    d5 = ab0 * x0 + ab1 * x1 + ab2 * x2
    d6 = ac0 * x0 + ac1 * x1 + ac2 * x2
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    if d1 <= 0.0 and d2 <= 0.0:
        c0, c1, c2 = a0, a1, a2
    elif d3 >= 0.0 and d4 <= d3:
        c0, c1, c2 = tri[1, 0], tri[1, 1], tri[1, 2]
    elif d6 >= 0.0 and d5 <= d6:
        c0, c1, c2 = tri[2, 0], tri[2, 1], tri[2, 2]
    elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = min(max(d1 / (d1 - d3) if d1 - d3 != 0.0 else 0.0, 0.0), 1.0)
        c0, c1, c2 = a0 + ab0 * t, a1 + ab1 * t, a2 + ab2 * t
    elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = min(max(d2 / (d2 - d6) if d2 - d6 != 0.0 else 0.0, 0.0), 1.0)
        c0, c1, c2 = a0 + ac0 * t, a1 + ac1 * t, a2 + ac2 * t
    elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        e = (d4 - d3) + (d5 - d6)
        t = min(max((d4 - d3) / e if e != 0.0 else 0.0, 0.0), 1.0)
        b0, b1, b2 = tri[1, 0], tri[1, 1], tri[1, 2]
        c0 = b0 + (tri[2, 0] - b0) * t
        c1 = b1 + (tri[2, 1] - b1) * t
        c2 = b2 + (tri[2, 2] - b2) * t
    else:
        denom = va + vb + vc
        v = vb / denom if denom != 0.0 else 0.0
        w = vc / denom if denom != 0.0 else 0.0
        c0, c1, c2 = a0 + ab0 * v + ac0 * w, a1 + ab1 * v + ac1 * w, a2 + ab2 * v + ac2 * w
    c0, c1, c2 = p0 - c0, p1 - c1, p2 - c2
    return math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)


@njit(**JIT)
def soup_distance(
    soups: MeshSoups, joint: int, p0: float, p1: float, p2: float, best: float
) -> tuple[float, int]:
    """The distance [m] from point p (joint ``joint``'s frame) to the nearest of the joint's
    triangles, if it is below ``best`` [m] (≥ 0).

    A leaf or a triangle whose box is no nearer than the best distance so far is skipped:
    none of its points is nearer.

    Returns:
        (distance, triangle index), or (``best``, -1) when no triangle is nearer than ``best``.
    """
    found = -1
    for leaf in range(soups.joint_leaves[joint], soups.joint_leaves[joint + 1]):
        if box_gap2(p0, p1, p2, soups.leaf_low[leaf], soups.leaf_high[leaf]) >= best * best:
            continue
        for t in range(soups.leaf_start[leaf], soups.leaf_start[leaf + 1]):
            if box_gap2(p0, p1, p2, soups.low[t], soups.high[t]) >= best * best:
                continue
            d = point_triangle_distance(p0, p1, p2, soups.triangles[t])
            if d < best:
                best, found = d, t
    return best, found


@njit(inline="always", **JIT)
def ball_bounds(
    model: ChainModel, soups: MeshSoups, q: Array, centres: Array, radii: Array,
    R: Array, p: Array, out: Array,
) -> None:  # fmt: skip
    """Cover-ball lower bound of one sample's (obstacle, joint) pairs [m].

    out[j, k] = min over the balls b on joint k of |C_b(q) − c_j| − r_b − r_j −
    :data:`BOUND_MARGIN`, with C_b = ⁰R_k offset_b + ⁰p_k; +inf for a joint without balls.

    Args:
        q: Joint positions [rad or m], shape (nq,).
        centres: Obstacle centres at this sample [m], shape (m, 3). radii: Shape (m,) [m].
        R, p: Work: the joint poses (:func:`~.kinematics.joint_placements`), (nq, 3, 3), (nq, 3).
        out: Out: shape (m, nq) [m].
    """
    joint_placements(model, q, R, p)
    for j in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[j, k] = np.inf
    for b in range(soups.ball_radius.shape[0]):
        k = soups.ball_joint[b]
        o0, o1, o2 = soups.ball_offset[b, 0], soups.ball_offset[b, 1], soups.ball_offset[b, 2]
        x0 = p[k, 0] + R[k, 0, 0] * o0 + R[k, 0, 1] * o1 + R[k, 0, 2] * o2
        x1 = p[k, 1] + R[k, 1, 0] * o0 + R[k, 1, 1] * o1 + R[k, 1, 2] * o2
        x2 = p[k, 2] + R[k, 2, 0] * o0 + R[k, 2, 1] * o1 + R[k, 2, 2] * o2
        for j in range(out.shape[0]):
            g0, g1, g2 = x0 - centres[j, 0], x1 - centres[j, 1], x2 - centres[j, 2]
            gap = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2) - soups.ball_radius[b] - radii[j]
            out[j, k] = min(out[j, k], gap - BOUND_MARGIN)


@njit(**JIT)
def levers(model: ChainModel, soups: MeshSoups, Q: Array, L: Array) -> None:
    """How far a ball centre of each joint moves per unit of each joint's motion, over the
    segments between any two samples of ``Q``.

    A point x of joint k's body, |x − ⁰p_k| ≤ reach_k (the farthest ball centre), moves under
    a revolute joint i of k's chain at |q̇_i| |x − ⁰p_i| (the axis passes through ⁰p_i), under
    a prismatic one at |q̇_i|. |x − ⁰p_i| ≤ reach_k + Σ |placement_l| (+ max |q_l| over ``Q``
    for a prismatic l) over the joints l from k up to i's child. So between samples a and b
    the point moves at most Σ_i |a_i − b_i| L[k, i].

    Args:
        Q: Joint positions [rad or m], shape (n, nq).
        L: Out: shape (nq, nq) [m/rad or 1]; row k is 0 for a joint without balls.
    """
    nj = model.parent.shape[0]
    for k in range(nj):
        for i in range(nj):
            L[k, i] = 0.0
    for k in range(nj):
        reach = -1.0
        for b in range(soups.ball_radius.shape[0]):
            if soups.ball_joint[b] == k:
                o = soups.ball_offset[b]
                reach = max(reach, math.sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2]))
        lever, i = reach, k
        while reach >= 0.0 and i >= 0:
            L[k, i] = (lever if model.kind[i] == REVOLUTE else 1.0) * (1.0 + 1e-9)
            t = model.placement_translation[i]
            lever += math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
            if model.kind[i] != REVOLUTE:
                shift = 0.0
                for s in range(Q.shape[0]):
                    shift = max(shift, abs(Q[s, i]))
                lever += shift
            i = model.parent[i]


@njit(**JIT)
def head_bounds(
    model: ChainModel, soups: MeshSoups, Q: Array, centres: Array, radii: Array,
    stride: int, work: MeshWork,
) -> int:  # fmt: skip
    """:func:`ball_bounds` of every ``stride``-th sample (the heads): ``work.heads[h]`` of
    sample h · stride, shape (H, m, nq) [m]. Returns the flat index of the smallest."""
    heads = work.heads
    m, nj = heads.shape[1], heads.shape[2]
    lowest, at = np.inf, 0
    for h in range(heads.shape[0]):
        s = h * stride
        ball_bounds(model, soups, Q[s], centres[s], radii, work.R, work.p, heads[h])
        for j in range(m):
            for k in range(nj):
                if heads[h, j, k] < lowest:
                    lowest, at = heads[h, j, k], (h * m + j) * nj + k
    return at


@njit(**JIT)
def near_samples(Q: Array, centres: Array, stride: int, work: MeshWork, best: float) -> None:
    """Which samples may hold a triple below ``best`` [m], by their head's bounds.

    Between sample s and its head e = ⌊s / stride⌋ · stride a ball centre of joint k moves
    at most Σ_i |q_i(s) − q_i(e)| L[k, i] (:func:`levers`) and obstacle j's centre
    |c_j(s) − c_j(e)|, and the bound by no more than their sum: s is near if
    heads[e, j, k] − that < ``best`` for some obstacle j and joint k.

    Args:
        Q, centres: Shapes (n, nq) [rad or m], (n, m, 3) [m].
        work: Reads ``heads`` (:func:`head_bounds`) and ``L``; writes ``near`` (n,).
    """
    heads, L, near = work.heads, work.L, work.near
    m, nj = heads.shape[1], heads.shape[2]
    for s in range(Q.shape[0]):
        h = s // stride
        e = h * stride
        near[s] = False
        for j in range(m):
            g0 = centres[s, j, 0] - centres[e, j, 0]
            g1 = centres[s, j, 1] - centres[e, j, 1]
            g2 = centres[s, j, 2] - centres[e, j, 2]
            moved = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            for k in range(nj):
                if near[s] or heads[h, j, k] == np.inf:  # decided, or no geometry on k
                    continue
                arm = 0.0
                for i in range(nj):
                    arm += abs(Q[s, i] - Q[e, i]) * L[k, i]
                near[s] = heads[h, j, k] - moved - arm * (1.0 + 1e-12) < best


@njit(**JIT)
def triple_distance(
    model: ChainModel, soups: MeshSoups, q: Array, centre: Array, radius: float,
    joint: int, best: float, R: Array, p: Array,
) -> tuple[float, int]:  # fmt: skip
    """The signed distance [m] of one (sample, obstacle, joint) triple, if below ``best``.

    x = ⁰R_kᵀ (c − ⁰p_k), the obstacle's centre in joint k's frame; the value is the
    distance from x to k's nearest triangle minus the obstacle's radius.

    Args:
        q: The sample's joint positions [rad or m], shape (nq,).
        centre: The obstacle's centre [m], shape (3,). radius: Its radius [m].
        joint: Kernel joint k. best: [m].
        R, p: Work arrays for the joint poses, shapes (nq, 3, 3), (nq, 3).

    Returns:
        (value, triangle index), or (``best``, -1) when the triple is not below ``best``.
    """
    joint_placements(model, q, R, p)
    c0, c1, c2 = centre[0] - p[joint, 0], centre[1] - p[joint, 1], centre[2] - p[joint, 2]
    x0 = R[joint, 0, 0] * c0 + R[joint, 1, 0] * c1 + R[joint, 2, 0] * c2
    x1 = R[joint, 0, 1] * c0 + R[joint, 1, 1] * c1 + R[joint, 2, 1] * c2
    x2 = R[joint, 0, 2] * c0 + R[joint, 1, 2] * c1 + R[joint, 2, 2] * c2
    d, t = soup_distance(soups, joint, x0, x1, x2, best + radius)
    if t < 0 or not d - radius < best:
        return best, -1
    return d - radius, t


@njit(**JIT)
def kept_triples(
    model: ChainModel, soups: MeshSoups, Q: Array, centres: Array, radii: Array,
    best: float, work: MeshWork,
) -> int:  # fmt: skip
    """The (sample, obstacle, joint) triples of the near samples whose :func:`ball_bounds` is
    below ``best`` [m]: their flat indices (s · m + j) · nq + k in ``work.kept[:t]`` and
    bounds in ``work.kept_bound[:t]``, in sample order. Returns t.
    """
    m, nj = radii.shape[0], model.parent.shape[0]
    bounds = work.bounds
    count = 0
    for s in range(Q.shape[0]):
        if not work.near[s]:
            continue
        ball_bounds(model, soups, Q[s], centres[s], radii, work.R, work.p, bounds)
        for j in range(m):
            for k in range(nj):
                if bounds[j, k] < best:
                    work.kept[count], work.kept_bound[count] = (s * m + j) * nj + k, bounds[j, k]
                    count += 1
    return count


@njit(**ALLOCATING)  # np.argsort allocates: with numba's runtime
def path_minimum(
    model: ChainModel, soups: MeshSoups, Q: Array, centres: Array, radii: Array,
    stride: int, work: MeshWork,
) -> tuple[float, int, int, int, int]:  # fmt: skip
    """Min over samples, obstacles and joints of the signed mesh-sphere distance [m].

    Branch and bound (module docstring): the bounds of the heads (every ``stride``-th
    sample, :func:`head_bounds`) and the exact value of the lowest; the samples that their
    head's bound, lowered by the motion since the head, does not rule out
    (:func:`near_samples`); their triples whose own bound is below the smallest value found
    (:func:`kept_triples`), exactly, in increasing order of bound (ties in index order),
    until a bound is not below it. The result does not depend on ``stride`` (≥ 1).

    Args:
        model: The chain, nq joints.
        soups: The cover balls and triangle soups.
        Q: Joint positions [rad or m], shape (n, nq).
        centres: Obstacle centres [m], shape (n, m, 3).
        radii: Obstacle radii [m], shape (m,).
        stride: Samples per head.
        work: :func:`mesh_work` (n, m, nq, stride).

    Returns:
        (distance [m], sample, geometry, obstacle, geometry-obstacle distances computed);
        (inf, -1, -1, -1, 0) when no joint has geometry.
    """
    m, nj = radii.shape[0], model.parent.shape[0]
    first = head_bounds(model, soups, Q, centres, radii, stride, work)
    s0, j0, k0 = first // (m * nj) * stride, (first // nj) % m, first % nj
    if not work.heads[s0 // stride, j0, k0] < np.inf:
        return np.inf, -1, -1, -1, 0
    R, p = work.R, work.p
    best, t = triple_distance(model, soups, Q[s0], centres[s0, j0], radii[j0], k0, np.inf, R, p)
    best_s, best_j, best_t = s0, j0, t
    evaluated = soups.geometries[k0]
    levers(model, soups, Q, work.L)
    near_samples(Q, centres, stride, work, best)
    count = kept_triples(model, soups, Q, centres, radii, best, work)
    order = np.argsort(work.kept_bound[:count], kind="mergesort")
    for i in range(count):
        if work.kept_bound[order[i]] >= best:
            break
        index = work.kept[order[i]]
        s, j, k = index // (m * nj), (index // nj) % m, index % nj
        if s == s0 and j == j0 and k == k0:
            continue
        value, t = triple_distance(model, soups, Q[s], centres[s, j], radii[j], k, best, R, p)
        evaluated += soups.geometries[k]
        if t >= 0:
            best, best_s, best_j, best_t = value, s, j, t
    return best, best_s, soups.geometry[best_t], best_j, evaluated
