"""The collision geometry of a URDF: its meshes and boxes loaded, as triangles in a link's frame.

The triangles are what :mod:`cbfsweep.core.meshes` measures the true clearance of, and what
:func:`cbfsweep.core.triangle_distance.uncovered_triangles` proves a sphere model covers.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..exceptions import ConfigError
from .bodies import mesh_package_dir

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]

# The 12 triangles of a box, as corner indices; corner k has signs ((k>>2)&1, (k>>1)&1, k&1).
_BOX_TRIANGLES = np.array(
    [
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5],  # x = -h, +h
        [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],  # y = -h, +h
        [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],  # z = -h, +h
    ]
)  # fmt: skip


def load_collision(
    model: pin.Model, urdf_path: Path, package_dirs: Sequence[Path] | None = None
) -> pin.GeometryModel:
    """The URDF's collision geometry for ``model``, meshes loaded (scale applied) as BVHs.

    Args:
        package_dirs: Folders against which ``package://`` mesh names resolve; by default
            the one holding ``example-robot-data/`` (:func:`cbfsweep.core.bodies.mesh_package_dir`).
    """
    dirs = [str(d) for d in (package_dirs or [mesh_package_dir()])]
    try:
        return pin.buildGeomFromUrdf(model, str(urdf_path), pin.COLLISION, package_dirs=dirs)
    except (RuntimeError, ValueError) as exc:
        raise ConfigError(f"cannot load the collision meshes of {urdf_path}: {exc}") from exc


def geometry_triangles(obj: pin.GeometryObject) -> Array:
    """The triangles of one collision geometry in its own frame [m], shape (n, 3, 3).

    A mesh gives the triangles of its BVH (the vertices as coal loaded them, mesh scale
    applied); a box its 12 surface triangles. Other shapes are refused.
    """
    geometry = obj.geometry
    if isinstance(geometry, coal.BVHModelBase):
        vertices = np.asarray(geometry.vertices(), dtype=float)
        indices = np.array(
            [[t[0], t[1], t[2]] for t in map(geometry.tri_indices, range(geometry.num_tris))],
            dtype=int,
        )
        return np.asarray(vertices[indices], dtype=float)
    if isinstance(geometry, coal.Box):
        half = np.asarray(geometry.halfSide, dtype=float)
        signs = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)]) * 2.0 - 1.0
        return np.asarray((signs * half)[_BOX_TRIANGLES], dtype=float)
    raise ConfigError(
        f"collision geometry {obj.name}: shape {type(geometry).__name__} is not supported "
        "(meshes and boxes are)"
    )


def link_geometries(model: pin.Model, geom_model: pin.GeometryModel, link: str) -> list[int]:
    """Indices in ``geom_model`` of the collision geometries attached to frame ``link``."""
    return [
        i
        for i, obj in enumerate(geom_model.geometryObjects)
        if model.frames[obj.parentFrame].name == link
    ]


def frame_triangles(model: pin.Model, geom_model: pin.GeometryModel, link: str) -> Array:
    """Every collision triangle of ``link`` in the coordinates of frame ``link`` [m], (n, 3, 3).

    A geometry's placement is relative to its parent joint; the frame's placement too, so
    the triangles are ``frame.placement⁻¹ · geometry.placement · vertex``.
    """
    frame = model.frames[model.getFrameId(link)]
    parts = []
    for i in link_geometries(model, geom_model, link):
        obj = geom_model.geometryObjects[i]
        if obj.parentJoint != frame.parentJoint:
            raise ConfigError(f"geometry {obj.name} and frame {link} move with different joints")
        to_frame = frame.placement.actInv(obj.placement)
        local = geometry_triangles(obj)
        parts.append(local @ to_frame.rotation.T + to_frame.translation)
    if not parts:
        raise ConfigError(f"link {link} has no collision geometry")
    return np.concatenate(parts)
