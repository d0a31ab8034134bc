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
from .bodies import builtin_bodies, builtin_urdf, protected_links, robot_name
from .kernel.mesh import HEAD_STRIDE, MeshSoups, mesh_work, path_minimum
from .kernel.model import ChainModel, chain_model
from .mesh_geometry import frame_triangles, geometry_triangles, link_geometries, load_collision
from .mesh_soups import LEAF_TRIANGLES, mesh_soups
from .triangle_distance import point_triangle_distance, uncovered_triangles

logger = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]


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


__all__ = [
    "LEAF_TRIANGLES",
    "MeshClearance",
    "MeshDistance",
    "frame_triangles",
    "geometry_triangles",
    "link_geometries",
    "load_collision",
    "mesh_soups",
    "point_triangle_distance",
    "uncovered_triangles",
]
