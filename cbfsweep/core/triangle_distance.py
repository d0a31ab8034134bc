"""Distances to triangles: a point's exact distance to the nearest triangle, and the triangles
a union of balls is not proven to cover.

The point-triangle distance is the one :mod:`cbfsweep.core.meshes` reports for an overlap (where
coal's is not the deepest), and the arithmetic that the compiled one
(:mod:`cbfsweep.core.kernel.mesh`) is held to.
"""

from __future__ import annotations

import logging

import numpy as np
import numpy.typing as npt

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]


def uncovered_triangles(
    triangles: Array, centres: Array, radii: Array, *, min_edge: float = 1e-4
) -> npt.NDArray[np.int64]:
    """Indices of the triangles not proven to lie inside the union of the balls.

    Proof by subdivision: a triangle whose three corners lie in one ball lies in it (a ball
    is convex); any other is cut in two at the middle of its longest edge, until every piece
    is inside one ball, or one of its corners is in no ball, or its longest edge is below
    ``min_edge`` [m] (in the last two cases the triangle it came from is reported). An empty
    result proves the cover of every point.

    Args:
        triangles: Shape (n, 3, 3) [m].
        centres: Ball centres, shape (m, 3) [m], in the same coordinates.
        radii: Shape (m,) [m].
    """
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    r2 = (np.asarray(radii, dtype=float) + 1e-12) ** 2
    pieces = np.asarray(triangles, dtype=float).reshape(-1, 3, 3)
    owner = np.arange(len(pieces))
    dead = np.zeros(len(pieces), dtype=bool)  # triangles with a point shown outside
    chunk = max(1, 2_000_000 // (9 * max(1, len(centres))))
    while len(pieces):
        inside = np.zeros(len(pieces), dtype=bool)
        bare = np.zeros(len(pieces), dtype=bool)
        for start in range(0, len(pieces), chunk):
            block = pieces[start : start + chunk]
            held = ((block[:, :, None, :] - centres[None, None]) ** 2).sum(axis=-1) <= r2
            inside[start : start + chunk] = held.all(axis=1).any(axis=1)
            # A corner in no ball is a point of the triangle outside the union: no need to cut.
            bare[start : start + chunk] = (~held.any(axis=2)).any(axis=1)
        dead[owner[bare]] = True
        keep = ~inside & ~dead[owner]
        pieces, owner = pieces[keep], owner[keep]
        # Edge k joins corners k and k+1 (mod 3).
        edges = np.linalg.norm(pieces[:, [1, 2, 0]] - pieces, axis=-1)
        longest = edges.argmax(axis=1)
        small = edges.max(axis=1, initial=0.0) < min_edge
        dead[owner[small]] = True
        pieces, owner, longest = pieces[~small], owner[~small], longest[~small]
        rows = np.arange(len(pieces))
        a = pieces[rows, longest]
        b = pieces[rows, (longest + 1) % 3]
        c = pieces[rows, (longest + 2) % 3]
        mid = (a + b) / 2
        pieces = np.concatenate([np.stack([a, mid, c], 1), np.stack([mid, b, c], 1)])
        owner = np.concatenate([owner, owner])
    return np.flatnonzero(dead)


def point_triangle_distance(points: Array, triangles: Array) -> Array:
    """Exact distance from each point to the nearest of the triangles [m].

    Args:
        points: Shape (p, 3) [m].
        triangles: Shape (n, 3, 3) [m].

    Returns:
        Shape (p,): min over triangles of the distance from the point to the closest point of
        the (filled) triangle, by Ericson's closest-point regions (Real-Time Collision
        Detection, §5.1.5).
    """
    p = np.asarray(points, dtype=float).reshape(-1, 1, 3)
    tri = np.asarray(triangles, dtype=float).reshape(1, -1, 3, 3)
    return np.asarray(np.linalg.norm(p - _closest_points(p, tri), axis=-1).min(axis=1), dtype=float)


def _closest_points(p: Array, tri: Array) -> Array:
    """The closest point of each (filled) triangle ``tri`` (..., 3, 3) to each point ``p``
    (..., 3), the two broadcast against each other [m]."""
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        # Face region first, then overwrite by edge and vertex regions where they apply.
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        closest = a + ab * v[..., None] + ac * w[..., None]
        t_ab = np.clip(np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0), 0, 1)
        t_ac = np.clip(np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0), 0, 1)
        t_bc = np.clip(
            np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0), 0, 1
        )
    regions = [
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b + (c - b) * t_bc[..., None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t_ac[..., None]),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t_ab[..., None]),
        ((d6 >= 0) & (d5 <= d6), np.broadcast_to(c, closest.shape)),
        ((d3 >= 0) & (d4 <= d3), np.broadcast_to(b, closest.shape)),
        ((d1 <= 0) & (d2 <= 0), np.broadcast_to(a, closest.shape)),
    ]
    for mask, point in regions:
        closest = np.where(mask[..., None], point, closest)
    return np.asarray(closest)
