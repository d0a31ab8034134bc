"""Fit the builtin sphere models of cbfsweep/core/bodies.py to the URDF collision meshes.

Usage: .venv/bin/python tools/fit_spheres.py [--tolerance 0.04] [--spacing 0.01]

For each robot (ur10, ur5, panda) and each protected link (cbfsweep.bodies.PROTECTED_LINKS):

1. The link's collision triangles in the link frame's coordinates (geometry placement and mesh
   scale applied); the BVH vertices pinocchio loaded are checked against the mesh files
   themselves (binary STL, read here).
2. If the spheres already fitted to links on the same joint cover them (proof by subdivision,
   cbfsweep.meshes.uncovered_triangles), the link gets no sphere of its own.
3. Otherwise the surface is sampled (triangles halved along their longest edge until every
   edge is at most --spacing, one sample kept per cube of side --spacing / 2; the UR tubes are
   made of 0.43 m long triangles, so the vertices alone say nothing about the middle of a
   tube). Candidate balls sit at the interior points of a grid (winding number ≥ 0.5) with
   radius depth + tolerance, which sticks out of the link's solid at most the tolerance
   (proof in fit_link). A greedy set cover picks candidates until every sample is held, then
   prune() drops balls whose samples the others can take, re-centred and grown, while each
   grown ball still sticks out at most the tolerance ("sticks out": the largest distance from
   a point of the ball to the link's solid, measured over 600 points of its surface; the
   figures printed at the end over 3000).
4. Centres are rounded to the mm, each radius grown by the centre's move and rounded up to the
   mm (the rounded ball holds the fitted one); while the proof of step 2 finds a triangle not
   covered, every radius of the link grows by 1 mm.

It prints the table to paste into cbfsweep/core/bodies.py (_TABLES), then per robot the sphere count
and the worst over-approximation.
"""

from __future__ import annotations

import argparse
import math
import struct
import sys
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
from scipy.optimize import minimize
from scipy.spatial.distance import cdist

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cbfsweep.core.bodies import PROTECTED_LINKS, builtin_urdf
from cbfsweep.core.mesh_geometry import frame_triangles, link_geometries, load_collision
from cbfsweep.core.triangle_distance import uncovered_triangles

MAX_SPHERES_PER_LINK = 20


def read_stl(path: Path) -> np.ndarray:
    """Vertices of a binary STL file, shape (3 n_triangles, 3)."""
    data = path.read_bytes()
    (count,) = struct.unpack_from("<I", data, 80)
    if len(data) != 84 + 50 * count:
        raise SystemExit(f"{path}: not a binary STL")
    rows = np.frombuffer(data, dtype=np.uint8, offset=84).reshape(count, 50)
    floats = rows[:, 12:48].copy().view("<f4").reshape(count, 3, 3)
    return floats.reshape(-1, 3).astype(float)


def check_mesh_vertices(geom_model: pin.GeometryModel) -> None:
    """Each BVH's vertices are the mesh file's vertices × meshScale (to float32 precision)."""
    for obj in geom_model.geometryObjects:
        if not obj.meshPath.lower().endswith(".stl"):
            continue
        bvh = np.asarray(obj.geometry.vertices())
        stl = np.unique(read_stl(Path(obj.meshPath)), axis=0) * np.asarray(obj.meshScale)
        distance = np.array([np.abs(stl - v).max(axis=1).min() for v in bvh])
        back = np.array([np.abs(bvh - v).max(axis=1).min() for v in stl])
        if distance.max() > 1e-6 or back.max() > 1e-6:
            raise SystemExit(f"{obj.name}: BVH vertices differ from {obj.meshPath}")


def surface_samples(triangles: np.ndarray, spacing: float) -> np.ndarray:
    """Corners of the triangles halved along their longest edge until each edge ≤ spacing."""
    pieces, done = triangles, [triangles.reshape(-1, 3)]
    while len(pieces):
        edges = np.linalg.norm(pieces[:, [1, 2, 0]] - pieces, axis=-1)
        pieces = pieces[edges.max(axis=1) > spacing]
        edges = np.linalg.norm(pieces[:, [1, 2, 0]] - pieces, axis=-1)
        k = edges.argmax(axis=1)
        rows = np.arange(len(pieces))
        a, b, c = pieces[rows, k], pieces[rows, (k + 1) % 3], pieces[rows, (k + 2) % 3]
        mid = (a + b) / 2
        done.append(mid)
        pieces = np.concatenate([np.stack([a, mid, c], 1), np.stack([mid, b, c], 1)])
    points = np.concatenate(done)
    # One sample per cube of side spacing / 2 (the first in the arrays' order).
    _, first = np.unique(np.floor(points / (spacing / 2)).astype(np.int64), axis=0,
                         return_index=True)  # fmt: skip
    return np.concatenate([triangles.reshape(-1, 3), points[np.sort(first)]])


def directions(n: int) -> np.ndarray:
    """n nearly uniform unit vectors (Fibonacci sphere)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + 5**0.5) * i
    s = np.sqrt(1 - z**2)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


#: Points of a ball's surface where the fit measures its excess, and where the table's is.
BALL_POINTS = directions(600)
REPORT_POINTS = directions(3000)


def winding_number(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Generalised winding number of each point, shape (p,): 1 inside a closed mesh, 0 out.

    Sum of the triangles' signed solid angles / 4π (Van Oosterom and Strackee); overlapping
    closed parts (the Panda's finger boxes) add up, so "inside" is ≥ 0.5.
    """
    a = triangles[None, :, 0] - points[:, None]
    b = triangles[None, :, 1] - points[:, None]
    c = triangles[None, :, 2] - points[:, None]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = (a * np.cross(b, c)).sum(-1)
    den = la * lb * lc + (a * b).sum(-1) * lc + (a * c).sum(-1) * lb + (b * c).sum(-1) * la
    return np.asarray(np.arctan2(det, den).sum(axis=1) / (2 * math.pi))


def triangle_bvh(triangles: np.ndarray) -> coal.BVHModelOBBRSS:
    """A coal BVH of a triangle soup, to measure point-surface distances quickly."""
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(triangles), 3 * len(triangles))
    bvh.addVertices(triangles.reshape(-1, 3))
    bvh.addTriangles(np.arange(3 * len(triangles)).reshape(-1, 3))
    bvh.endModel()
    return bvh


def surface_distance(points: np.ndarray, bvh: coal.BVHModelOBBRSS) -> np.ndarray:
    """Distance from each point to the nearest triangle [m], shape (p,)."""
    request, result, probe = coal.DistanceRequest(), coal.DistanceResult(), coal.Sphere(1e-9)
    identity = coal.Transform3s()
    out = np.empty(len(points))
    for i, point in enumerate(points):
        result.clear()
        out[i] = coal.distance(bvh, identity, probe, coal.Transform3s(np.eye(3), point),
                               request, result) + 1e-9  # fmt: skip
    return out


def interior_candidates(triangles: np.ndarray, spacing: float) -> np.ndarray:
    """Grid points at ``spacing`` [m] inside the link's solid (winding number ≥ 0.5)."""
    corners = triangles.reshape(-1, 3)
    low, high = corners.min(axis=0), corners.max(axis=0)
    axes = [np.arange(lo, hi, spacing) for lo, hi in zip(low, high, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    chunk = max(1, 400_000 // len(triangles))
    inside = np.concatenate(
        [winding_number(grid[i : i + chunk], triangles) >= 0.5 for i in range(0, len(grid), chunk)]
    )
    return grid[inside]


class Solid:
    """A link's triangles, with what measuring a ball's excess needs."""

    def __init__(self, triangles: np.ndarray) -> None:
        self.triangles = triangles
        self.bvh = triangle_bvh(triangles)

    def excess(
        self,
        centre: np.ndarray,
        radius: float,
        tolerance: float = 0.0,
        where: np.ndarray = BALL_POINTS,
    ) -> float:
        """How far the ball sticks out of the solid [m].

        Max over the points ``where`` (unit vectors) of the ball's surface of their distance to
        the mesh, counting only points outside it (winding number < 0.5). Points nearer than
        ``tolerance / 2`` to the surface count as outside without the (costly) inside test,
        which can only overstate a figure below ``tolerance / 2``.
        """
        points = centre + radius * where
        distance = surface_distance(points, self.bvh)
        far = distance > tolerance / 2
        near_max = float(distance[~far].max(initial=0.0))
        if not far.any():
            return near_max
        outside = winding_number(points[far], self.triangles) < 0.5
        return max(near_max, float(distance[far][outside].max(initial=0.0)))


def fit_link(
    points: np.ndarray, solid: Solid, tolerance: float, spacing: float
) -> list[tuple[np.ndarray, float]]:
    """(centre, radius) of a small set of balls that holds every sample point.

    Candidates are the interior grid points (``spacing`` apart), each with radius
    depth(c) + t, depth being the distance to the surface. Such a ball sticks out at most t:
    a point y of it outside the solid leaves the solid, on the segment from c, at a surface
    point z with |c − z| ≥ depth(c), so its distance to the solid is at most
    |y − c| − |z − c| ≤ t. Greedy set cover over those balls (each step takes the ball
    holding most samples not yet held), then :func:`prune`.
    """
    candidates = interior_candidates(solid.triangles, spacing)
    if not len(candidates):
        raise SystemExit("no interior grid point; use a smaller --spacing")
    reach = surface_distance(candidates, solid.bvh) + tolerance
    holds = np.concatenate(
        [
            cdist(candidates[i : i + 500], points) <= reach[i : i + 500, None]
            for i in range(0, len(candidates), 500)
        ]
    )  # (candidates, points)
    uncovered = np.ones(len(points), dtype=bool)
    chosen: list[int] = []
    while uncovered.any():
        gains = holds[:, uncovered].sum(axis=1)
        best = int(gains.argmax())
        if gains[best] == 0:
            raise SystemExit("samples no candidate ball holds; use a smaller --spacing")
        chosen.append(best)
        uncovered &= ~holds[best]
    centres = candidates[chosen]
    # Each sample goes to the chosen ball that holds it with the most room.
    room = reach[chosen][:, None] - cdist(centres, points)
    owner = room.argmax(axis=0)
    radii = np.array([np.linalg.norm(points[owner == j] - c, axis=1).max(initial=0.0)
                      for j, c in enumerate(centres)])  # fmt: skip
    return prune(centres, radii, owner, points, solid, tolerance)


def enclosing_ball(points: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, float]:
    """A small ball holding every point: the minimax centre by Nelder-Mead from ``start``."""

    def radius(c: np.ndarray) -> float:
        return float(np.sqrt(((points - c) ** 2).sum(axis=1).max()))

    best = minimize(radius, start, method="Nelder-Mead", options={"xatol": 1e-5, "fatol": 1e-6})
    centre = best.x if best.fun < radius(start) else start
    return np.asarray(centre), radius(centre)


def prune(
    centres: np.ndarray,
    radii: np.ndarray,
    owner: np.ndarray,
    points: np.ndarray,
    solid: Solid,
    tolerance: float,
) -> list[tuple[np.ndarray, float]]:
    """Drop balls while the others can grow to hold their samples within the tolerance.

    The set cover's bound depth(c) + t is tight across a tube but not along it, so a ball's
    samples can often go to its neighbours (each sample to the one that needs to grow least),
    grown about their centres or re-centred on what they then hold, and every changed ball
    measured (:meth:`Solid.excess`) still within the tolerance. Smallest balls first; repeat
    until no ball can go.
    """
    keep = [j for j in range(len(centres)) if (owner == j).any()]
    dropped = True
    while dropped and len(keep) > 1:
        dropped = False
        for j in sorted(keep, key=lambda j: (radii[j], j)):
            others = [i for i in keep if i != j]
            mine = points[owner == j]
            growth = cdist(mine, centres[others]) - radii[others]
            target = np.array(others)[growth.argmin(axis=1)]
            takers = sorted(set(target.tolist()))
            # Either the takers only grow about their centres, or each is re-centred on the
            # samples it then holds; every ball that moves or grows is measured.
            grown_radii = radii.copy()
            for i in takers:
                reach = np.linalg.norm(mine[target == i] - centres[i], axis=1).max()
                grown_radii[i] = max(radii[i], reach)
            moved_centres, moved_radii = centres.copy(), radii.copy()
            for i in takers:
                held = np.concatenate([points[owner == i], mine[target == i]])
                moved_centres[i], moved_radii[i] = enclosing_ball(held, centres[i])
            options = [
                (centres, grown_radii, [i for i in takers if grown_radii[i] > radii[i]]),
                (moved_centres, moved_radii, takers),
            ]
            for new_centres, new_radii, changed in options:
                if all(
                    solid.excess(new_centres[i], new_radii[i], tolerance) <= tolerance
                    for i in changed
                ):
                    owner[np.flatnonzero(owner == j)] = target
                    centres, radii, keep, dropped = new_centres, new_radii, others, True
                    break
            if dropped:
                break
    if len(keep) > MAX_SPHERES_PER_LINK:
        raise SystemExit(f"{len(keep)} spheres for one link; raise --tolerance")
    return [(centres[j], float(radii[j])) for j in keep]


def ceil_mm(x: float) -> float:
    return math.ceil(x * 1000 - 1e-9) / 1000


def fit_robot(robot: str, tolerance: float, spacing: float) -> list[tuple[str, list, float]]:
    """[(link, [(offset, radius), ...], worst excess)] for ``robot``'s protected links."""
    urdf = builtin_urdf(robot)
    model = pin.buildModelFromUrdf(str(urdf))
    geom_model = load_collision(model, urdf)
    check_mesh_vertices(geom_model)
    fitted: list[tuple[str, list, float]] = []
    for link in PROTECTED_LINKS[robot]:
        if not model.existFrame(link) or not link_geometries(model, geom_model, link):
            raise SystemExit(f"{robot}: link {link} has no frame or no collision geometry")
        frame = model.frames[model.getFrameId(link)]
        triangles = frame_triangles(model, geom_model, link)
        # Spheres of earlier links on the same joint, in this frame's coordinates.
        centres, radii = [], []
        for other, spheres, _ in fitted:
            other_frame = model.frames[model.getFrameId(other)]
            if other_frame.parentJoint == frame.parentJoint:
                to_here = frame.placement.actInv(other_frame.placement)
                centres += [to_here.act(np.array(o)) for o, _ in spheres]
                radii += [r for _, r in spheres]
        if radii and not len(uncovered_triangles(triangles, np.array(centres), np.array(radii))):
            fitted.append((link, [], 0.0))
            continue
        points = surface_samples(triangles, spacing)
        solid = Solid(triangles)
        balls = fit_link(points, solid, tolerance, spacing)
        rounded = [np.round(c, 3) for c, _ in balls]
        # The rounded ball holds the fitted one: |c' − c| + r ≤ r'.
        radii_mm = [
            ceil_mm(r + float(np.linalg.norm(c_mm - c)) + 1e-4)
            for (c, r), c_mm in zip(balls, rounded, strict=True)
        ]
        grown = 0
        while len(uncovered_triangles(triangles, np.array(rounded), np.array(radii_mm))):
            radii_mm = [round(r + 0.001, 3) for r in radii_mm]
            grown += 1
        worst = max(
            solid.excess(c, r, where=REPORT_POINTS) for c, r in zip(rounded, radii_mm, strict=True)
        )
        print(f"# {robot} {link}: {len(balls)} spheres, grown {grown} mm for the cover, "
              f"worst excess {worst:.4f} m", file=sys.stderr)  # fmt: skip
        spheres = [(tuple(float(x) for x in c), r) for c, r in zip(rounded, radii_mm, strict=True)]
        fitted.append((link, spheres, worst))
    return fitted


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tolerance", type=float, default=0.04, help="[m]")
    parser.add_argument("--spacing", type=float, default=0.01, help="[m]")
    args = parser.parse_args()
    summary = []
    print(
        f"# Generated by tools/fit_spheres.py (tolerance {args.tolerance:.3f} m): "
        "(frame, (x, y, z), radius) [m]."
    )
    print("_TABLES: dict[str, tuple[tuple[str, tuple[float, float, float], float], ...]] = {")
    for robot in PROTECTED_LINKS:
        fitted = fit_robot(robot, args.tolerance, args.spacing)
        print(f'    "{robot}": (')
        for link, spheres, _ in fitted:
            for offset, radius in spheres:
                xyz = ", ".join(f"{x + 0.0:.3f}" for x in offset)
                print(f'        ("{link}", ({xyz}), {radius:.3f}),')
        print("    ),")
        counts = ", ".join(f"{link} {len(s)}" for link, s, _ in fitted)
        total = sum(len(s) for _, s, _ in fitted)
        worst = max(w for _, _, w in fitted)
        summary.append(f"# {robot}: {total} spheres ({counts}); worst excess {worst:.4f} m")
    print("}")
    print("\n".join(summary))


if __name__ == "__main__":
    main()
