"""The URDF collision meshes of an arm, and their true clearance to sphere obstacles (coal).

This is the ground truth that the sphere models of :mod:`cbfsweep.core.bodies` approximate. It is
far too slow for the control loop (one coal distance from a UR10 link mesh to a sphere costs
25–140 µs here, the nearer the dearer), but cheap enough to check every state of a run by
branch and bound (docs/scenario.md, section "Whole-arm sphere models").

Signed distance. A link's collision geometry counts as the soup of its surface triangles, not
as a solid: the value of a link-sphere pair is ``min over triangles T of dist(c, T) − r``, with
``c`` and ``r`` the obstacle's centre and radius. It is the gap when positive; when negative,
the obstacle's surface crosses the link's, and ``−value`` is how deep the obstacle reaches past
the nearest triangle, measured from its centre (for a sphere against a triangle that is the
penetration depth). A sphere wholly inside a link's closed surface, touching no triangle,
would count as clear; an obstacle cannot get there without crossing the surface first, and
a run's states are one step apart.

coal (``coal.distance``) gives that value exactly when it is positive. When a mesh and the
sphere overlap, coal returns the penetration of the first overlapping triangle its traversal
meets, which is not the deepest (measured: −0.049 m where the deepest triangle gives −0.082
m); so a negative coal value is replaced by the point-triangle minimum computed here over
the geometry's triangles (:func:`point_triangle_distance`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..exceptions import ConfigError
from .bodies import builtin_bodies, builtin_urdf, mesh_package_dir, protected_links, robot_name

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
        evaluated: Geometry-obstacle distances computed (coal calls); the brute force makes
            n · m · (number of geometries).
    """

    distance: float
    sample: int
    link: str
    obstacle: int
    evaluated: int


#: The margin [m] by which :meth:`MeshClearance.min_clearance` trusts a value computed in
#: numpy rather than by coal on Pinocchio's poses: the numpy poses of :class:`_ChainPoses`
#: agree with Pinocchio's, and the numpy point-triangle distances with coal's mesh-sphere
#: distances, to ~1e-15 m (tests/test_bodies.py checks 1e-12), so a numpy value lowered by
#: 1e-9 m is a true lower bound of coal's.
NUMPY_MARGIN = 1e-9

#: Most (sample, obstacle, joint) triples whose numpy distances rank the coal calls of
#: :meth:`MeshClearance.min_clearance`. Past it (a link whose distance barely changes over
#: the run, so that every sample stays within its sphere bound's slack) numpy costs more per
#: triple than coal (about 0.23 against 0.19 ms for a UR10 link), and coal runs on each in the
#: order of its bound.
NUMPY_TRIPLES = 256


#: Kept triples past which :meth:`MeshClearance.min_clearance` first raises their bounds by
#: the motion between samples (:meth:`MeshClearance._prune_by_motion`), the distances it
#: computes per round, and its most rounds (past them the kept triples go on as they are).
MOTION_TRIPLES = 16
MOTION_PICKS = 32
MOTION_ROUNDS = 64

#: Samples per window of :meth:`MeshClearance.min_clearance_path`: only its cost depends on it.
PATH_STRIDE = 10


class _ChainPoses:
    """World poses of some joints over many configurations at once, in numpy.

    Each joint's pose is its parent's, times its placement in the parent, times its motion:
    a rotation about a constant axis (revolute) or a shift along one (prismatic). That covers
    every joint with one configuration variable and a constant motion axis (Pinocchio's RX,
    RY, RZ, PX, PY, PZ and their unaligned forms); :meth:`build` gives None for a chain with
    any other joint, and the caller keeps Pinocchio. These poses rank and prune the branch
    and bound of :meth:`MeshClearance.min_clearance` only (lowered by :data:`NUMPY_MARGIN`);
    coal always gets Pinocchio's poses, so the distance is the same to the bit.
    """

    def __init__(
        self,
        chain: list[tuple[int, int, Array, Array, Array, bool]],
        outputs: list[int],
    ) -> None:
        # chain: (joint, parent's slot or -1, placement rotation, placement translation,
        # axis, revolute) in kinematic order; outputs: the slot of each requested joint.
        self._chain = chain
        self._outputs = outputs

    @classmethod
    def build(cls, model: pin.Model, joints: Sequence[int]) -> _ChainPoses | None:
        """The chain from the root to ``joints``, or None if a joint on it is not covered."""
        needed: set[int] = set()
        for joint in joints:
            while joint > 0:
                needed.add(joint)
                joint = int(model.parents[joint])
        order = sorted(needed)  # a parent's index is below its children's in Pinocchio
        slot = {joint: k for k, joint in enumerate(order)}
        chain = []
        for joint in order:
            jmodel = model.joints[joint]
            if jmodel.nq != 1 or jmodel.nv != 1:
                return None
            jdata = jmodel.createData()
            jmodel.calc(jdata, pin.neutral(model))
            subspace = np.array(jdata.S).reshape(6)
            linear, angular = subspace[:3], subspace[3:]
            at_zero = np.array(jdata.M.homogeneous)
            if not np.allclose(at_zero, np.eye(4), atol=1e-12):
                return None
            if np.allclose(linear, 0.0, atol=1e-12) and np.isclose(np.linalg.norm(angular), 1.0):
                axis, revolute = angular, True
            elif np.allclose(angular, 0.0, atol=1e-12) and np.isclose(np.linalg.norm(linear), 1.0):
                axis, revolute = linear, False
            else:
                return None
            placement = model.jointPlacements[joint]
            parent = int(model.parents[joint])
            chain.append(
                (
                    int(jmodel.idx_q),
                    slot.get(parent, -1),
                    np.array(placement.rotation),
                    np.array(placement.translation),
                    np.array(axis, dtype=float),
                    revolute,
                )
            )
        return cls(chain, [slot[j] for j in joints])

    def motion_bounds(self, qs: Array, reach: Sequence[float]) -> Array:
        """How far a point of each requested joint's link can move per unit of each
        configuration variable, shape (J, nq) [m/rad or m/m], over the segments between any
        two of the configurations ``qs`` (n, nq).

        A point x of joint J's link, at most ``reach[J]`` from J's origin, moves under joint
        i of J's chain at |q̇_i| |x − o_i| (revolute; o_i on its axis) or |q̇_i| (prismatic).
        |x − o_i| is at most the sum over the joints k after i up to J of |placement_k| (plus
        |q_k| for a prismatic k, whose largest value over ``qs`` bounds it on the segments)
        plus ``reach[J]``. So between configurations a and b the point moves at most
        Σ_i |a_i − b_i| L[J, i].
        """
        nq = qs.shape[1]
        shift = np.abs(qs).max(axis=0)
        out = np.zeros((len(self._outputs), nq))
        for row, slot in enumerate(self._outputs):
            lever = float(reach[row])
            while slot >= 0:  # from the joint up to the root
                idx_q, parent, _, p0, _, revolute = self._chain[slot]
                out[row, idx_q] = lever if revolute else 1.0
                lever += float(np.linalg.norm(p0)) + (0.0 if revolute else float(shift[idx_q]))
                slot = parent
        return out * (1 + 1e-9)

    def poses(self, qs: Array) -> tuple[Array, Array]:
        """Rotations (n, J, 3, 3) and translations (n, J, 3) of the requested joints."""
        n = len(qs)
        rotations: list[Array] = []
        translations: list[Array] = []
        for idx_q, parent, R0, p0, axis, revolute in self._chain:
            value = qs[:, idx_q]
            if revolute:  # Rodrigues: R = I cos θ + sin θ [u]× + (1 − cos θ) u uᵀ
                cos, sin = np.cos(value), np.sin(value)
                ux, uy, uz = axis
                cross = np.array([[0.0, -uz, uy], [uz, 0.0, -ux], [-uy, ux, 0.0]])
                motion = (
                    cos[:, None, None] * np.eye(3)
                    + sin[:, None, None] * cross
                    + (1.0 - cos)[:, None, None] * np.outer(axis, axis)
                )
                local_R, local_p = R0 @ motion, np.broadcast_to(p0, (n, 3))
            else:
                local_R = np.broadcast_to(R0, (n, 3, 3))
                local_p = p0 + value[:, None] * (R0 @ axis)
            if parent < 0:
                rotations.append(np.asarray(local_R))
                translations.append(np.asarray(local_p))
            else:
                R_parent, p_parent = rotations[parent], translations[parent]
                rotations.append(R_parent @ local_R)
                translations.append(np.einsum("nij,nj->ni", R_parent, local_p) + p_parent)
        return (
            np.stack([rotations[k] for k in self._outputs], axis=1),
            np.stack([translations[k] for k in self._outputs], axis=1),
        )


class MeshClearance:
    """True distance from the collision meshes of some links to sphere obstacles.

    Args:
        model: The robot's Pinocchio model (``pin.buildModelFromUrdf(urdf_path)``).
        urdf_path: The URDF whose collision geometry is loaded.
        links: Frame names of the links whose collision geometries count; each must have one.
        package_dirs: As for :func:`load_collision`.

    The exact bound that makes :meth:`min_clearance` fast needs balls that cover the meshes:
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
        self._chain = _ChainPoses.build(model, self._joints)
        # Each joint's triangles in the joint's frame, with a ball around each triangle.
        self._joint_triangles: list[Array] = []
        self._joint_reach: list[float] = []  # largest |x| of a corner, joint's frame [m]
        self._triangle_balls: list[tuple[Array, Array]] = []
        self._triangle_planes: list[tuple[Array, Array]] = []
        for members in self._joint_objects:
            soup = np.concatenate(
                [
                    self._triangles[k] @ self._object_placements[k][0].T
                    + self._object_placements[k][1]
                    for k in members
                ]
            ) if members else np.zeros((0, 3, 3))  # fmt: skip
            centre = soup.mean(axis=1)
            radius = np.linalg.norm(soup - centre[:, None, :], axis=-1).max(axis=1, initial=0.0)
            normal = np.cross(soup[:, 1] - soup[:, 0], soup[:, 2] - soup[:, 0])
            length = np.linalg.norm(normal, axis=1)
            normal = np.divide(normal, length[:, None], out=np.zeros_like(normal),
                               where=length[:, None] > 0)  # fmt: skip
            self._joint_triangles.append(soup)
            reach = np.linalg.norm(soup.reshape(-1, 3), axis=1).max(initial=0.0)
            self._joint_reach.append(float(reach) * (1 + 1e-9) + 1e-12)
            self._triangle_balls.append((centre, radius * (1 + 1e-9) + 1e-12))
            self._triangle_planes.append((normal, (normal * centre).sum(axis=1)))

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

    def _soup_distance(self, joint: int, points: Array) -> Array:
        """Distance [m] from each point (k, 3), in joint ``joint``'s frame, to the nearest of
        its geometries' triangles, in numpy. Only the triangles that may hold the nearest
        point are measured: the nearest is no farther than the nearest centroid (a point of
        its triangle), and a triangle is no nearer than its plane nor than the ball around it.
        """
        triangles = self._joint_triangles[joint]
        centre, radius = self._triangle_balls[joint]
        normal, offset = self._triangle_planes[joint]
        out = np.empty(len(points))
        step = max(1, 1_000_000 // max(1, len(triangles)))
        for lo in range(0, len(points), step):
            p = points[lo : lo + step]
            gap = np.linalg.norm(p[:, None, :] - centre[None], axis=-1)  # (k, t)
            reach = gap.min(axis=1) * (1 + 1e-12) + 1e-15
            plane = np.abs(p @ normal.T - offset)
            rows, cols = np.nonzero(np.maximum(gap - radius, plane) <= reach[:, None])
            d = np.linalg.norm(p[rows] - _closest_points(p[rows], triangles[cols]), axis=-1)
            out[lo : lo + step] = np.minimum.reduceat(d, np.searchsorted(rows, np.arange(len(p))))
        return out

    def _numpy_values(
        self, rotations: Array, translations: Array, centres: Array, radii: Array,
        triples: tuple[npt.NDArray[np.intp], ...],
    ) -> Array:  # fmt: skip
        """The signed distance of each (sample, obstacle, joint) triple, in numpy [m]."""
        samples, obstacles, joints = triples
        out = np.empty(len(samples))
        for joint in np.unique(joints):
            sel = joints == joint
            s, j = samples[sel], obstacles[sel]
            # R⁻¹ (c − t): each obstacle centre in the joint's frame.
            offset = centres[s, j] - translations[s, joint]
            local = np.einsum("kji,kj->ki", rotations[s, joint], offset)
            out[sel] = self._soup_distance(int(joint), local) - radii[j]
        return out

    def _prune_by_motion(
        self,
        rotations: Array,
        translations: Array,
        centres: Array,
        radii: Array,
        bounds: Array,
        start: tuple[float, tuple[int, ...]],
        tolerance: float,
    ) -> tuple[Array, float, tuple[int, ...]]:
        """Raise the lower bounds (n, m, J) by the distances of some triples and the motion
        between samples [m]; returns the bounds, the cut and its anchor triple.

        In joint J's frame the triangles stay put and obstacle j's centre is at
        x_s = R_sᵀ (c_s − p_s); the distance to the triangles is 1-Lipschitz in x, so the
        numpy distance d_e of a triple bounds every sample s of the same obstacle and joint
        by d_e − |x_s − x_e| (lowered by :data:`NUMPY_MARGIN`), and sets the cut to
        min(d_e) + margin − ``tolerance``. Each round computes the distances of up to
        :data:`MOTION_PICKS` triples below the cut, spread over them in sample order (and the
        one with the lowest bound), until at most :data:`MOTION_TRIPLES` are below the cut or
        :data:`MOTION_ROUNDS` rounds ran. This is what keeps many samples close in time cheap.
        """
        bounds = bounds.copy()
        cut, anchor = start
        known = np.zeros(bounds.shape, dtype=bool)
        # Each obstacle's centre in each joint's frame, (n, m, J, 3).
        offset = centres[:, :, None, :] - translations[:, None, :, :]
        local = np.einsum("nJki,nmJk->nmJi", rotations, offset)
        picks = tuple(np.array([i]) for i in anchor)
        values = self._numpy_values(rotations, translations, centres, radii, picks)
        for _ in range(MOTION_ROUNDS):
            known[picks] = True
            for s, j, joint, value in zip(*picks, values, strict=True):
                gap = np.linalg.norm(local[:, j, joint] - local[s, j, joint], axis=1)
                lower = value - NUMPY_MARGIN - gap * (1 + 1e-12)
                bounds[:, j, joint] = np.maximum(bounds[:, j, joint], lower)
                if value + NUMPY_MARGIN - tolerance < cut:
                    cut, anchor = value + NUMPY_MARGIN - tolerance, (int(s), int(j), int(joint))
            live = bounds < cut
            if np.count_nonzero(live) <= MOTION_TRIPLES:
                break
            candidates = np.flatnonzero(live & ~known)
            if not len(candidates):
                break
            step = -(-len(candidates) // MOTION_PICKS)
            lowest = candidates[int(np.argmin(bounds.flat[candidates]))]
            chosen = np.union1d(candidates[step // 2 :: step], [lowest])
            picks = np.unravel_index(chosen, bounds.shape)
            values = self._numpy_values(rotations, translations, centres, radii, picks)
        return bounds, cut, anchor

    def min_clearance_path(
        self,
        qs: Array,
        centres: Array,
        radii: Array,
        *,
        stride: int = PATH_STRIDE,
        tolerance: float = 0.0,
    ) -> MeshDistance:
        """:meth:`min_clearance` over every sample of a path, by windows of ``stride`` samples.

        The first sample of each window (its head) goes to :meth:`min_clearance`. Between a
        head e and a sample s of its window every point of joint J's link moves at most
        Σ_i |q_i(s) − q_i(e)| L[J, i] (:meth:`_ChainPoses.motion_bounds`) and the obstacle's
        centre |c(s) − c(e)|, and the distance by no more than their sum; so the head's
        sphere bound minus the window's largest such motion bounds every sample of the
        window. Only the windows whose bound is below the heads' minimum (minus
        ``tolerance``) go to :meth:`min_clearance`, sample by sample. The result is
        :meth:`min_clearance` of all samples: the same guarantee (exact with ``tolerance``
        0), whatever the stride; the stride only sets the cost. Without numpy chain poses
        (:class:`_ChainPoses`) every sample goes to :meth:`min_clearance`.

        Args:
            qs, centres, radii: As for :meth:`min_clearance` (samples in path order: the
                bound holds for any order, it prunes when neighbours are close).
            stride: Samples per window, ≥ 1.
        """
        qs, centres, radii = self._check(qs, centres, radii)
        if stride < 1:
            raise ConfigError(f"stride must be >= 1, got {stride}")
        n = len(qs)
        if self._chain is None or n <= stride:
            return self.min_clearance(qs, centres, radii, tolerance=tolerance)
        heads = np.arange(0, n, stride)
        best = self.min_clearance(qs[heads], centres[heads], radii, tolerance=tolerance)
        best = best._replace(sample=int(heads[best.sample]))
        rotations, translations = self._chain.poses(qs[heads])
        bounds = self._bounds(rotations, translations, centres[heads], radii) - NUMPY_MARGIN
        window = np.arange(n) // stride
        lipschitz = self._chain.motion_bounds(qs, self._joint_reach)  # (J, nq)
        arm_move = np.abs(qs - qs[heads][window]) @ lipschitz.T  # (n, J)
        obstacle_move = np.linalg.norm(centres - centres[heads][window], axis=2)  # (n, m)
        window_bounds = (
            bounds
            - np.maximum.reduceat(arm_move, heads)[:, None, :]
            - np.maximum.reduceat(obstacle_move, heads)[:, :, None]
        ).min(axis=(1, 2))
        open_windows = window_bounds < best.distance + NUMPY_MARGIN - tolerance
        rest = np.flatnonzero(open_windows[window] & (np.arange(n) % stride != 0))
        evaluated = best.evaluated
        if len(rest):
            inner = self.min_clearance(qs[rest], centres[rest], radii, tolerance=tolerance)
            evaluated += inner.evaluated
            if inner.distance < best.distance:
                best = inner._replace(sample=int(rest[inner.sample]))
        logger.debug("path mesh clearance: %d of %d windows opened", open_windows.sum(),
                     len(heads))  # fmt: skip
        return best._replace(evaluated=evaluated)

    def min_clearance(
        self,
        qs: Array,
        centres: Array,
        radii: Array,
        *,
        exhaustive: bool = False,
        tolerance: float = 0.0,
    ) -> MeshDistance:
        """The minimum signed mesh-to-sphere distance over samples, links and obstacles.

        Branch and bound, in three stages. The sphere bounds of every (sample, obstacle,
        joint) triple (the balls on a joint hold the geometries on it) keep the triples whose
        bound is below the numpy distance of the triple with the lowest bound. Past
        :data:`NUMPY_TRIPLES` kept triples (many samples near the minimum: a slow arm, or
        samples close in time), the motion bound raises the bounds
        (:meth:`_prune_by_motion`). The kept triples get their distance in numpy (point to
        triangle, on the numpy poses of :class:`_ChainPoses`), and coal runs on them from the
        nearest up, on Pinocchio's poses, until a numpy distance lowered by
        :data:`NUMPY_MARGIN` is not below the smallest coal distance found: no later triple
        can be nearer. The distance is coal's (or, for an overlap, the point-triangle minimum
        below), whatever the numpy values; they only choose which triples coal runs on,
        usually one or two. If still more than :data:`NUMPY_TRIPLES` triples are kept, coal
        runs on them in the order of their bound instead, until a bound is not below the
        smallest distance found.

        Args:
            qs: Configurations, shape (n, nq) [rad].
            centres: Each obstacle's centre at each sample, shape (n, m, 3) [m].
            radii: Obstacle radii, shape (m,) [m].
            exhaustive: Run coal at every sample, obstacle and geometry (the brute force the
                bound is tested against).
            tolerance: [m], ≥ 0. A triple is dropped once its bound is above the smallest
                distance found minus ``tolerance``: the result is a distance at one of the
                samples, and no sample's is below it by more than ``tolerance`` (plus
                :data:`NUMPY_MARGIN`). 0: the exact minimum.
        """
        qs, centres, radii = self._check(qs, centres, radii)
        if not (math.isfinite(tolerance) and tolerance >= 0.0):
            raise ConfigError(f"tolerance must be finite and >= 0 [m], got {tolerance}")
        pinocchio_poses = self._chain is None or exhaustive  # else coal's come sample by sample
        if pinocchio_poses:
            rotations, translations = self._joint_poses(qs)
            bounds = self._bounds(rotations, translations, centres, radii)
        else:  # numpy poses for the bounds; coal gets Pinocchio's, sample by sample
            assert self._chain is not None
            rotations, translations = self._chain.poses(qs)
            bounds = self._bounds(rotations, translations, centres, radii) - NUMPY_MARGIN
        if exhaustive:  # every triple, in the order of its bound
            order = np.argsort(bounds, axis=None, kind="stable")
            triples = np.unravel_index(order[np.isfinite(bounds.flat[order])], bounds.shape)
            values = np.full(len(triples[0]), -np.inf)
        else:
            # The numpy value of the triple with the lowest bound is an upper bound of the
            # minimum; the triples whose bound is below it get their numpy value, and coal
            # runs on them from the lowest value up, until a value (lowered by the margin) is
            # not below the smallest coal distance found.
            first = np.unravel_index(int(np.argmin(bounds)), bounds.shape)
            if not np.isfinite(bounds[first]):
                triples = (np.zeros(0, dtype=int),) * 3
            else:
                ceiling = self._numpy_values(rotations, translations, centres, radii,
                                             tuple(np.array([i]) for i in first))  # fmt: skip
                # The anchor (the triple whose numpy value sets the cut) stays in: with a
                # tolerance its own bound may be above the cut.
                cut = float(ceiling[0]) + NUMPY_MARGIN - tolerance
                anchor: tuple[int, ...] = tuple(int(i) for i in first)
                if np.count_nonzero(bounds < cut) > MOTION_TRIPLES:
                    bounds, cut, anchor = self._prune_by_motion(
                        rotations, translations, centres, radii, bounds, (cut, anchor), tolerance
                    )
                keep = bounds < cut
                keep[anchor] = True
                triples = np.nonzero(keep)
            if len(triples[0]) <= NUMPY_TRIPLES:
                values = self._numpy_values(rotations, translations, centres, radii, triples)
                order = np.argsort(values, kind="stable")
            else:  # coal on each, in the order of its bound (numpy would cost more)
                values = bounds[triples]
                order = np.argsort(values, kind="stable")
            triples = tuple(t[order] for t in triples)
            values = values[order]
        poses: dict[int, tuple[Array, Array]] = {}
        spheres = [coal.Sphere(float(r)) for r in radii]
        best = (np.inf, -1, -1, -1)
        evaluated = 0
        for s, j, joint, estimate in zip(*triples, values, strict=True):
            if estimate - NUMPY_MARGIN >= best[0]:
                break
            if pinocchio_poses:
                rotation, translation = rotations[s], translations[s]
            else:
                if int(s) not in poses:
                    sample_R, sample_p = self._joint_poses(qs[s : s + 1])
                    poses[int(s)] = (sample_R[0], sample_p[0])
                rotation, translation = poses[int(s)]
            value, k = self._mesh_distance(rotation, translation, centres[s, j],
                                           spheres[j], int(joint))  # fmt: skip
            evaluated += len(self._joint_objects[joint])
            if value < best[0]:
                best = (value, int(s), k, int(j))
        distance, sample, k, obstacle = best
        logger.debug("mesh clearance %.4f m after %d of %d coal calls", distance, evaluated,
                     len(qs) * len(radii) * len(self._objects))  # fmt: skip
        return MeshDistance(float(distance), sample, self._object_links[k], obstacle, evaluated)
