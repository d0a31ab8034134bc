"""The arrays of the compiled mesh clearance: each joint's triangles cut into leaves, and the
boxes and cover balls of its branch and bound (:class:`~cbfsweep.core.kernel.mesh.MeshSoups`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from .kernel.mesh import MeshSoups

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]


#: Most triangles of a leaf of :class:`~.kernel.mesh.MeshSoups` (neighbours along the widest
#: axis of their centroids). The 12000 states of a UR10 stall that stays near the obstacle
#: cost 14 ms with 32, 16 ms with 16, and 65 ms with a ball around each triangle instead of
#: the boxes and no leaves.
LEAF_TRIANGLES = 32


def _leaves(centroids: Array, members: npt.NDArray[np.intp]) -> list[npt.NDArray[np.intp]]:
    """``members`` (indices into ``centroids`` (T, 3)) cut at the median of the widest axis of
    their centroids until each piece has at most :data:`LEAF_TRIANGLES`."""
    if len(members) <= LEAF_TRIANGLES:
        return [members]
    points = centroids[members]
    axis = int(np.argmax(points.max(axis=0) - points.min(axis=0)))
    ordered = members[np.argsort(points[:, axis], kind="stable")]
    half = len(ordered) // 2
    return _leaves(centroids, ordered[:half]) + _leaves(centroids, ordered[half:])


def mesh_soups(
    njoints: int,
    joint_triangles: dict[int, tuple[Array, npt.NDArray[np.intp]]],
    balls: Sequence[tuple[int, Array, float]],
) -> MeshSoups:
    """The arrays of the compiled mesh clearance (:class:`~.kernel.mesh.MeshSoups`).

    Args:
        njoints: Kernel joints nq (Pinocchio's ``njoints − 1``).
        joint_triangles: Per kernel joint with geometry: its triangles in its frame [m],
            (T_k, 3, 3), and the geometry index of each, (T_k,).
        balls: (kernel joint, centre in its frame [m], radius [m]) of each cover ball.
    """
    margin = 1e-12  # boxes a hair larger than the corners' extremes: conservative rounding
    joint_leaves = np.zeros(njoints + 1, dtype=np.int64)
    leaf_start, triangles, geometry = [0], [], []
    for k in range(njoints):
        pieces: list[npt.NDArray[np.intp]] = []
        if k in joint_triangles:
            soup, owner = joint_triangles[k]
            pieces = _leaves(soup.mean(axis=1), np.arange(len(soup)))
            triangles += [soup[piece] for piece in pieces]
            geometry += [owner[piece] for piece in pieces]
            leaf_start += list(leaf_start[-1] + np.cumsum([len(p) for p in pieces]))
        joint_leaves[k + 1] = joint_leaves[k] + len(pieces)
    flat = np.ascontiguousarray(np.concatenate(triangles), dtype=float)
    corners = [t.reshape(-1, 3) for t in triangles]
    owners = np.concatenate(geometry).astype(np.int64)
    geometries = np.zeros(njoints, dtype=np.int64)
    for k, (_, owner) in joint_triangles.items():
        geometries[k] = len(np.unique(owner))
    return MeshSoups(
        ball_joint=np.array([b[0] for b in balls], dtype=np.int64),
        ball_offset=np.array([b[1] for b in balls], dtype=float).reshape(-1, 3),
        ball_radius=np.array([b[2] for b in balls], dtype=float),
        joint_leaves=joint_leaves,
        leaf_start=np.array(leaf_start, dtype=np.int64),
        leaf_low=np.array([c.min(axis=0) for c in corners]) - margin,
        leaf_high=np.array([c.max(axis=0) for c in corners]) + margin,
        triangles=flat,
        low=flat.min(axis=1) - margin,
        high=flat.max(axis=1) + margin,
        geometry=owners,
        geometries=geometries,
    )
