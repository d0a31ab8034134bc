"""The URDF collision meshes of an arm, and their true clearance to sphere obstacles.

This is the ground truth that the sphere models of :mod:`cbfsweep.core.bodies` approximate,
over every state of a run: :meth:`MeshClearance.min_clearance_path` runs a compiled branch and
bound (:mod:`cbfsweep.core.kernel.mesh`; docs/scenario.md, section "True mesh clearance"),
:meth:`MeshClearance.min_clearance` the same minimum by coal (``coal.distance``, 25–140 µs per
UR10 link mesh and sphere), its reference.

Signed distance. A link's collision geometry counts as the soup of its surface triangles, not
as a solid: the value of a link-sphere pair is ``min over triangles T of dist(c, T) − r``, with
``c`` and ``r`` the obstacle's centre and radius. It is the gap when positive; when negative,
the obstacle's surface crosses the link's, and ``−value`` is how deep the obstacle reaches past
the nearest triangle, measured from its centre (for a sphere against a triangle that is the
penetration depth). A sphere wholly inside a link's closed surface, touching no triangle,
would count as clear; an obstacle cannot get there without crossing the surface first, and
a run's states are one step apart.

coal gives that value when it is positive (to 1e-15 m of the point-triangle minimum). When a
mesh and the sphere overlap, coal returns the penetration of the first overlapping triangle
its traversal meets, which is not the deepest (measured: −0.049 m where the deepest triangle
gives −0.082 m); so a negative coal value is replaced by the point-triangle minimum computed
here over the geometry's triangles (:func:`point_triangle_distance`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..exceptions import ConfigError
from .bodies import builtin_bodies, builtin_urdf, mesh_package_dir, protected_links, robot_name
from .kernel.mesh import HEAD_STRIDE, MeshSoups, mesh_work, path_minimum
from .kernel.model import ChainModel, chain_model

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


class MeshDistance(NamedTuple):
    """The closest approach of the protected meshes to the obstacles over a run.

    Attributes:
        distance: Min over samples, links and obstacles of the signed mesh-sphere distance
            [m] (negative: penetration, see the module docstring).
        sample: Index of the sample that attains it.
        link: The link that attains it.
        obstacle: Index of the obstacle that attains it.
        evaluated: Geometry-obstacle distances computed (coal calls, or point-triangle
            minima of a joint's geometries, counted per geometry); the brute force makes
            n · m · (number of geometries).
    """

    distance: float
    sample: int
    link: str
    obstacle: int
    evaluated: int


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


class MeshClearance:
    """True distance from the collision meshes of some links to sphere obstacles.

    Args:
        model: The robot's Pinocchio model (``pin.buildModelFromUrdf(urdf_path)``).
        urdf_path: The URDF whose collision geometry is loaded.
        links: Frame names of the links whose collision geometries count; each must have one.
        package_dirs: As for :func:`load_collision`.

    The exact bounds that make both methods fast need balls that cover the meshes:
    the builtin sphere model when ``urdf_path`` is one of its robots' installed URDF (same
    name and content) and ``links`` are among its protected links (the cover is proven by
    tests/test_bodies.py), otherwise one ball per geometry around all its vertices (it holds
    their convex hull, hence the geometry).
    """

    def __init__(
        self,
        model: pin.Model,
        urdf_path: Path,
        links: Sequence[str],
        package_dirs: Sequence[Path] | None = None,
    ) -> None:
        self.model = model
        self.data = model.createData()
        geom_model = load_collision(model, urdf_path, package_dirs)
        with_geometry = sorted(
            {model.frames[o.parentFrame].name for o in geom_model.geometryObjects}
        )
        objects: list[pin.GeometryObject] = []
        for link in links:
            found = link_geometries(model, geom_model, link) if model.existFrame(link) else []
            if not found:
                raise ConfigError(
                    f"link {link!r} has no collision geometry in {Path(urdf_path).name}; "
                    f"links with one: {', '.join(with_geometry)}"
                )
            objects += [geom_model.geometryObjects[i] for i in found]
        if not objects:
            raise ConfigError("MeshClearance needs at least one link")
        self.links = tuple(links)
        self._objects = objects
        self._object_links = [model.frames[o.parentFrame].name for o in objects]
        self._joints = sorted({o.parentJoint for o in objects})
        self._object_joint = [self._joints.index(o.parentJoint) for o in objects]
        self._joint_objects = [
            [k for k, j in enumerate(self._object_joint) if j == joint]
            for joint in range(len(self._joints))
        ]
        self._triangles = [geometry_triangles(o) for o in objects]
        self._object_placements = [
            (np.array(o.placement.rotation), np.array(o.placement.translation)) for o in objects
        ]
        balls = self._cover_balls(model, Path(urdf_path), links, objects)
        # The bound of a joint's geometries uses the balls on that joint (the builtin models
        # cover each link with spheres on its own joint); a joint without any gets one ball
        # per geometry.
        balls = [b for b in balls if b[0] in self._joints]
        for obj in objects:
            if not any(b[0] == obj.parentJoint for b in balls):
                balls += self._vertex_balls([obj])
        self._ball_joint = np.array([self._joints.index(j) for j, _, _ in balls])
        self._ball_offset = np.array([o for _, o, _ in balls], dtype=float)
        self._ball_radius = np.array([r for _, _, r in balls], dtype=float)
        self._request = coal.DistanceRequest()
        self._result = coal.DistanceResult()
        # Each joint's triangles in the joint's frame.
        self._joint_triangles = [
            np.concatenate([self._triangles[k] @ self._object_placements[k][0].T
                            + self._object_placements[k][1] for k in members])
            for members in self._joint_objects
        ]  # fmt: skip
        self._compiled = self._compiled_model(balls)

    def _compiled_model(
        self, balls: list[tuple[int, Array, float]]
    ) -> tuple[ChainModel, MeshSoups] | None:
        """The chain and soups of :meth:`min_clearance_path`'s compiled branch and bound;
        None for a model the kernel does not take (:func:`~.kernel.model.chain_model`)."""
        try:
            chain = chain_model(self.model)
        except ConfigError as exc:
            logger.debug("mesh clearance by coal alone: %s", exc)
            return None
        per_joint = {
            joint - 1: (soup, np.concatenate([np.full(len(self._triangles[k]), k)
                                              for k in self._joint_objects[slot]]))
            for slot, (joint, soup) in enumerate(zip(self._joints, self._joint_triangles,
                                                     strict=True))
        }  # fmt: skip
        kernel_balls = [(joint - 1, offset, radius) for joint, offset, radius in balls]
        return chain, mesh_soups(self.model.njoints - 1, per_joint, kernel_balls)

    @staticmethod
    def _cover_balls(
        model: pin.Model, urdf_path: Path, links: Sequence[str], objects: list[pin.GeometryObject]
    ) -> list[tuple[int, Array, float]]:
        """(parent joint, centre in the joint's coordinates [m], radius [m]) of each ball."""
        name = robot_name(urdf_path)
        # The builtin model covers the meshes of the installed URDF only: an edited file of
        # the same name could have other ones.
        if (
            name is not None
            and set(links) <= set(protected_links(name))
            and builtin_bodies(name)
            and urdf_path.read_bytes() == builtin_urdf(name).read_bytes()
        ):
            balls = []
            for body in builtin_bodies(name):
                frame = model.frames[model.getFrameId(body.frame)]
                centre = frame.placement.act(np.array(body.offset))
                balls.append((int(frame.parentJoint), np.array(centre), body.radius))
            return balls
        return MeshClearance._vertex_balls(objects)

    @staticmethod
    def _vertex_balls(objects: list[pin.GeometryObject]) -> list[tuple[int, Array, float]]:
        """One ball per geometry around all its vertices (it holds their convex hull)."""
        balls = []
        for obj in objects:
            corners = geometry_triangles(obj).reshape(-1, 3)
            centre = (corners.min(axis=0) + corners.max(axis=0)) / 2
            radius = float(np.linalg.norm(corners - centre, axis=1).max()) * (1 + 1e-9)
            balls.append((int(obj.parentJoint), obj.placement.act(centre), radius + 1e-9))
        return balls

    def _joint_poses(self, qs: Array) -> tuple[Array, Array]:
        """Rotations (n, J, 3, 3) and translations (n, J, 3) of the used joints, world frame."""
        model, data, joints = self.model, self.data, self._joints
        fk, poses = pin.forwardKinematics, []
        for q in qs:  # Pinocchio's matrices collected in a list and copied once
            fk(model, data, q)
            poses += [data.oMi[joint].homogeneous for joint in joints]
        pose = np.reshape(poses, (len(qs), len(joints), 4, 4))
        return pose[:, :, :3, :3], pose[:, :, :3, 3]

    def _check(self, qs: Array, centres: Array, radii: Array) -> tuple[Array, Array, Array]:
        qs = np.asarray(qs, dtype=float)
        centres = np.asarray(centres, dtype=float)
        radii = np.asarray(radii, dtype=float)
        nq = self.model.nq
        if qs.ndim != 2 or qs.shape[1] != nq or len(qs) == 0:
            raise ConfigError(f"qs must have shape (n ≥ 1, {nq}), got {qs.shape}")
        if radii.ndim != 1 or len(radii) == 0:
            raise ConfigError(f"radii must have shape (m ≥ 1,), got {radii.shape}")
        expected = (len(qs), len(radii), 3)
        if centres.shape != expected:
            raise ConfigError(f"centres must have shape {expected}, got {centres.shape}")
        if not (np.isfinite(qs).all() and np.isfinite(centres).all()):
            raise ConfigError("qs and centres must be finite")
        if not (np.isfinite(radii).all() and (radii > 0).all()):
            raise ConfigError(f"every radius must be finite and > 0 [m], got {radii}")
        return qs, centres, radii

    def sphere_bounds(self, qs: Array, centres: Array, radii: Array) -> Array:
        """Lower bounds of the mesh distance per (sample, obstacle) [m], shape (n, m).

        ``min_i |C_i(q) − c_j| − r_i − r_j`` over the cover balls i: every point of every
        protected triangle lies in some ball, so no triangle is nearer to obstacle j.
        """
        qs, centres, radii = self._check(qs, centres, radii)
        rotations, translations = self._joint_poses(qs)
        return np.asarray(self._bounds(rotations, translations, centres, radii).min(axis=2))

    def _bounds(self, rotations: Array, translations: Array, centres: Array, radii: Array) -> Array:
        """Lower bounds per (sample, obstacle, joint of ``self._joints``) [m], (n, m, J).

        The bound of joint J uses the balls on J, which hold J's geometries; a joint without
        geometry gets +inf.
        """
        R = rotations[:, self._ball_joint]  # (n, B, 3, 3)
        balls = np.einsum("nbij,bj->nbi", R, self._ball_offset) + translations[:, self._ball_joint]
        gaps = np.linalg.norm(balls[:, :, None, :] - centres[:, None, :, :], axis=-1)
        gaps = gaps - self._ball_radius[None, :, None] - radii[None, None, :]  # (n, B, m)
        out = np.full((len(rotations), len(radii), len(self._joints)), np.inf)
        for j in set(self._object_joint):
            out[:, :, j] = gaps[:, self._ball_joint == j, :].min(axis=1)
        return out

    def _mesh_distance(
        self,
        rotation: Array,
        translation: Array,
        centre: Array,
        obstacle: coal.Sphere,
        joint: int,
    ) -> tuple[float, int]:
        """(min signed distance [m], object index) of joint ``joint``'s geometries to a sphere."""
        sphere_pose = coal.Transform3s(np.eye(3), centre)
        best, best_object = np.inf, -1
        for k in self._joint_objects[joint]:
            R_g, p_g = self._object_placements[k]
            R, p = rotation[joint] @ R_g, rotation[joint] @ p_g + translation[joint]
            pose = coal.Transform3s(R, p)
            self._result.clear()
            value = coal.distance(self._objects[k].geometry, pose, obstacle, sphere_pose,
                                  self._request, self._result)  # fmt: skip
            if value < 0:
                # coal's mesh traversal stops at the first penetrating triangle it meets (it
                # prunes every box not nearer than the value found), so it is not the deepest.
                local = (centre - p) @ R  # R⁻¹ (c − p)
                value = point_triangle_distance(local, self._triangles[k])[0] - obstacle.radius
            if value < best:
                best, best_object = value, k
        return float(best), best_object

    def min_clearance_path(
        self, qs: Array, centres: Array, radii: Array, *, stride: int = HEAD_STRIDE
    ) -> MeshDistance:
        """:meth:`min_clearance` over every sample of a path, by the compiled branch and bound
        (:func:`~.kernel.mesh.path_minimum`): cover-ball bounds at every ``stride``-th sample,
        motion bounds in between, exact point-triangle distances from the lowest bound up.

        The value is the point-triangle minimum minus the radius (module docstring) on the
        kernel's poses: coal's to 1e-15 m (rounding) when positive. Without a compiled chain
        (a joint the kernel does not take) it is :meth:`min_clearance`.

        Args:
            qs, centres, radii: As for :meth:`min_clearance` (samples in path order: the
                motion bound holds for any order, it prunes when neighbours are close).
            stride: Samples per head, ≥ 1; only the cost depends on it.
        """
        qs, centres, radii = self._check(qs, centres, radii)
        if stride < 1:
            raise ConfigError(f"stride must be >= 1, got {stride}")
        if self._compiled is None:
            return self.min_clearance(qs, centres, radii)
        chain, soups = self._compiled
        work = mesh_work(len(qs), len(radii), self.model.nq, stride)
        distance, sample, k, obstacle, evaluated = path_minimum(
            chain, soups, np.ascontiguousarray(qs), np.ascontiguousarray(centres), radii,
            stride, work,
        )  # fmt: skip
        return MeshDistance(float(distance), int(sample), self._object_links[k], int(obstacle),
                            int(evaluated))  # fmt: skip

    def min_clearance(
        self, qs: Array, centres: Array, radii: Array, *, exhaustive: bool = False
    ) -> MeshDistance:
        """The minimum signed mesh-to-sphere distance over samples, links and obstacles, by
        coal on Pinocchio's poses: the reference of :meth:`min_clearance_path`.

        The sphere bounds of every (sample, obstacle, joint) triple (the balls on a joint
        hold the geometries on it) order the triples; coal runs on them from the lowest
        bound up, until a bound is not below the smallest distance found: no later triple
        can be nearer. The distance is coal's (or, for an overlap, the point-triangle minimum
        of the module docstring), the same bits as the brute force.

        Args:
            qs: Configurations, shape (n, nq) [rad].
            centres: Each obstacle's centre at each sample, shape (n, m, 3) [m].
            radii: Obstacle radii, shape (m,) [m].
            exhaustive: Run coal at every sample, obstacle and geometry (the brute force).
        """
        qs, centres, radii = self._check(qs, centres, radii)
        rotations, translations = self._joint_poses(qs)
        bounds = self._bounds(rotations, translations, centres, radii)
        order = np.argsort(bounds, axis=None, kind="stable")
        order = order[np.isfinite(bounds.flat[order])]
        spheres = [coal.Sphere(float(r)) for r in radii]
        best = (np.inf, -1, -1, -1)
        evaluated = 0
        for s, j, joint in zip(*np.unravel_index(order, bounds.shape), strict=True):
            if not exhaustive and bounds[s, j, joint] >= best[0]:
                break
            value, k = self._mesh_distance(rotations[s], translations[s], centres[s, j],
                                           spheres[j], int(joint))  # fmt: skip
            evaluated += len(self._joint_objects[joint])
            if value < best[0]:
                best = (value, int(s), k, int(j))
        distance, sample, k, obstacle = best
        logger.debug("mesh clearance %.4f m after %d of %d coal calls", distance, evaluated,
                     len(qs) * len(radii) * len(self._objects))  # fmt: skip
        return MeshDistance(float(distance), sample, self._object_links[k], obstacle, evaluated)
