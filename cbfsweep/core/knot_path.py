"""Joint paths through knots: quintic segments, exact q, q̇, q̈ at every knot, C² in between;
and the waypoint rule that gives a via point its velocity and acceleration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .trajectory import Reference

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class KnotPath:
    """Quintic Hermite segments through knots: exact q, q̇, q̈ at every knot, C² in between.

    On [t_k, t_{k+1}], τ = t − t_k, q(τ) = q_k + q̇_k τ + q̈_k τ²/2 + c₃ τ³ + c₄ τ⁴ + c₅ τ⁵, whose
    c₃, c₄, c₅ make q, q̇, q̈ at t_{k+1} those of knot k+1. Before t_0 and after the last knot
    it holds the end knot's q with q̇ = q̈ = 0.

    Attributes:
        t: Knot times [s], shape (K,), increasing, K ≥ 2.
        q: Positions [rad], shape (K, n). v: velocities [rad/s], a: accelerations [rad/s²].
    """

    t: Array
    q: Array
    v: Array
    a: Array

    def coefficients(self) -> tuple[Array, Array, Array]:
        """(c₃, c₄, c₅) of every segment, each shape (K − 1, n) [rad/s³, rad/s⁴, rad/s⁵]."""
        h = np.diff(self.t)[:, None]
        q0, v0, a0 = self.q[:-1], self.v[:-1], self.a[:-1]
        r0 = self.q[1:] - (q0 + v0 * h + 0.5 * a0 * h * h)  # what the cubic part must add
        r1 = (self.v[1:] - v0 - a0 * h) * h
        r2 = (self.a[1:] - a0) * h * h
        c3 = (10.0 * r0 - 4.0 * r1 + 0.5 * r2) / h**3
        c4 = (-15.0 * r0 + 7.0 * r1 - r2) / h**4
        c5 = (6.0 * r0 - 3.0 * r1 + 0.5 * r2) / h**5
        return c3, c4, c5

    def at(self, t: Array) -> Reference:
        """q, q̇, q̈ at times ``t`` [s], shape (N,) -> each (N, n)."""
        t = np.asarray(t, dtype=float)
        c3, c4, c5 = self.coefficients()
        k = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 2)
        tau = (t - self.t[k])[:, None]
        q0, v0, a0 = self.q[k], self.v[k], self.a[k]
        q = q0 + tau * (v0 + tau * (0.5 * a0 + tau * (c3[k] + tau * (c4[k] + tau * c5[k]))))
        v = v0 + tau * (a0 + tau * (3.0 * c3[k] + tau * (4.0 * c4[k] + tau * 5.0 * c5[k])))
        a = a0 + tau * (6.0 * c3[k] + tau * (12.0 * c4[k] + tau * 20.0 * c5[k]))
        for outside, end in ((t < self.t[0], 0), (t >= self.t[-1], -1)):
            q[outside] = self.q[end]
            v[outside], a[outside] = 0.0, 0.0
        last = t == self.t[-1]  # the last knot itself: its own velocity and acceleration
        v[last], a[last] = self.v[-1], self.a[-1]
        return Reference(t=t, q=q, v=v, a=a)


def via_velocities(t: Array, q: Array) -> Array:
    """The waypoint rule's velocities [rad/s], shape (K, n), at the via points ``q`` (K, n) at
    times ``t`` (K,): zero at both ends; at an inner point, per joint, the mean of the slopes
    of the two segments it joins when they have the same sign, else zero (the joint turns
    there, so it stops: no overshoot past a via point)."""
    slopes = np.diff(q, axis=0) / np.diff(t)[:, None]
    v = np.zeros_like(q)
    inner = 0.5 * (slopes[:-1] + slopes[1:])
    v[1:-1] = np.where(slopes[:-1] * slopes[1:] > 0.0, inner, 0.0)
    return v


def via_accelerations(t: Array, v: Array) -> Array:
    """The waypoint rule's accelerations [rad/s²], shape (K, n): zero at both ends; at an inner
    point the centred slope of the via velocities ``v`` (K, n) at times ``t`` (K,),
    (v_{k+1} − v_{k−1}) / (t_{k+1} − t_{k−1})."""
    a = np.zeros_like(v)
    a[1:-1] = (v[2:] - v[:-2]) / (t[2:] - t[:-2])[:, None]
    return a


def waypoint_path(t: Array, q: Array) -> KnotPath:
    """The waypoint rule: quintic segments through ``q`` (K, n) [rad] at ``t`` (K,) [s] with
    :func:`via_velocities` and :func:`via_accelerations` at the via points."""
    t, q = np.asarray(t, dtype=float), np.asarray(q, dtype=float)
    v = via_velocities(t, q)
    return KnotPath(t, q, v, via_accelerations(t, v))


__all__ = ["KnotPath", "via_accelerations", "via_velocities", "waypoint_path"]
