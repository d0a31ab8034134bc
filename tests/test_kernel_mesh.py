"""The compiled mesh clearance (cbfsweep.core.kernel.mesh) against numpy and coal.

The point-triangle distance against ``meshes.point_triangle_distance`` in every closest-point
region and on degenerate triangles; a joint's soup distance against the brute force over its
triangles; the motion levers as inequalities on Pinocchio's poses; the path minimum against
coal at every sample (``min_clearance(exhaustive=True)``) for the UR10, UR5 and Panda; and the
stored value of four paper runs.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cbfsweep.core.bodies import PROTECTED_LINKS, builtin_urdf
from cbfsweep.core.compiled import run_inputs
from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.core.kernel.mesh import head_bounds, levers, mesh_work, near_samples, soup_distance
from cbfsweep.core.kernel.mesh import point_triangle_distance as compiled_distance
from cbfsweep.core.kernel.run import filtered_run
from cbfsweep.core.meshes import MeshClearance, point_triangle_distance
from cbfsweep.core.simulate import Simulator

ROBOTS = ("ur10", "ur5", "panda")


@pytest.fixture(scope="module", params=ROBOTS)
def clearance(request: pytest.FixtureRequest) -> MeshClearance:
    urdf = builtin_urdf(request.param)
    return MeshClearance(pin.buildModelFromUrdf(str(urdf)), urdf, PROTECTED_LINKS[request.param])


def compiled(points: np.ndarray, triangle: np.ndarray) -> np.ndarray:
    """The compiled distance from each point (p, 3) to one triangle (3, 3) [m]."""
    return np.array([compiled_distance(*p, triangle) for p in points])


def region_points(triangle: np.ndarray, rng: np.random.Generator) -> list[tuple[np.ndarray, float]]:
    """A point in each of the 7 closest-point regions of a triangle (3, 3), off its plane,
    with its distance [m] by construction: beyond each corner along the outer bisector,
    beyond each edge's midpoint across the edge, and above an inner point."""
    a, b, c = triangle
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal)
    out = []
    for corner, u, v in ((a, b, c), (b, c, a), (c, a, b)):
        h, s = rng.uniform(-1, 1), rng.uniform(0.1, 1)
        outward = -((u - corner) / np.linalg.norm(u - corner) + (v - corner)
                    / np.linalg.norm(v - corner))  # fmt: skip
        outward /= np.linalg.norm(outward)
        out.append((corner + s * outward + h * normal, float(np.hypot(s, h))))
        middle = (corner + u) / 2
        across = np.cross(u - corner, normal)
        across /= np.linalg.norm(across)
        if across @ (v - middle) > 0:
            across = -across
        out.append((middle + s * across + h * normal, float(np.hypot(s, h))))
    h, (v, w) = rng.uniform(-1, 1), rng.uniform(0.1, 0.45, size=2)
    out.append((a + v * (b - a) + w * (c - a) + h * normal, abs(h)))
    return out


def test_point_triangle_distance_equals_numpy_in_every_region() -> None:
    rng = np.random.default_rng(41)
    seen = 0
    for triangle in rng.normal(size=(60, 3, 3)):
        for point, expected in region_points(triangle, rng):
            reference = point_triangle_distance(point[None], triangle[None])[0]
            assert reference == pytest.approx(expected, abs=1e-12)  # the region is the one meant
            assert abs(compiled(point[None], triangle)[0] - reference) <= 1e-12
            seen += 1
    assert seen == 60 * 7


def test_point_triangle_distance_on_degenerate_triangles() -> None:
    """Two corners equal, all three equal, collinear and nearly collinear corners: the zero
    denominators take the same branches as numpy's."""
    rng = np.random.default_rng(43)
    for _ in range(20):
        a, b = rng.normal(size=(2, 3))
        for triangle in (
            np.array([a, a, b]), np.array([a, b, b]), np.array([a, b, a]), np.array([a, a, a]),
            np.array([a, b, a + 2.5 * (b - a)]), np.array([a, b, (a + b) / 2 + 1e-9]),
        ):  # fmt: skip
            points = np.concatenate([rng.normal(size=(30, 3)) * 2, triangle])
            reference = point_triangle_distance(points, triangle[None])
            assert np.abs(compiled(points, triangle) - reference).max() <= 1e-12
            assert np.isfinite(reference).all()


def test_soup_distance_skips_only_triangles_that_cannot_be_nearest(
    clearance: MeshClearance,
) -> None:
    """The leaves' and triangles' boxes prune: the value is the brute force over every
    triangle of the joint, and a bound at or below it gives (bound, -1)."""
    assert clearance._compiled is not None
    _, soups = clearance._compiled
    rng = np.random.default_rng(11)
    for joint, triangles in zip(clearance._joints, clearance._joint_triangles, strict=True):
        points = rng.uniform(-0.6, 0.6, size=(60, 3))
        points[:10] = triangles[rng.integers(len(triangles), size=10)].mean(axis=1)  # on it
        exact = point_triangle_distance(points, triangles)
        for point, value in zip(points, exact, strict=True):
            got, t = soup_distance(soups, joint - 1, *point, np.inf)
            assert abs(got - value) <= 1e-12
            nearest = point_triangle_distance(point[None], soups.triangles[t][None])[0]
            assert abs(nearest - got) <= 1e-12
            assert soup_distance(soups, joint - 1, *point, value * 1.001 + 1e-9)[0] == got
            bound = value * 0.999
            assert soup_distance(soups, joint - 1, *point, bound) == (bound, -1)


@pytest.mark.parametrize("name", ["ur10", "panda"])
def test_levers_bound_the_motion_of_every_ball_centre(name: str) -> None:
    """Between two configurations a ball centre of joint k moves at most Σ_i |Δq_i| L[k, i]
    (the Panda has prismatic fingers after revolute joints)."""
    urdf = builtin_urdf(name)
    model = pin.buildModelFromUrdf(str(urdf))
    mesh = MeshClearance(model, urdf, PROTECTED_LINKS[name])._compiled
    assert mesh is not None
    chain, soups = mesh
    rng = np.random.default_rng(23)
    low = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -3.0)
    high = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, 3.0)
    data, tightest = model.createData(), 0.0
    for _ in range(20):
        qs = rng.uniform(low, high, size=(2, model.nq))
        L = np.empty((model.nq, model.nq))
        levers(chain, soups, qs, L)
        allowed = np.abs(qs[0] - qs[1]) @ L.T  # (nq,)
        centres = []
        for q in qs:
            pin.forwardKinematics(model, data, q)
            centres.append([data.oMi[int(k) + 1].act(o) for k, o in
                            zip(soups.ball_joint, soups.ball_offset, strict=True)])  # fmt: skip
        moved = np.linalg.norm(np.subtract(*centres), axis=1)
        assert (moved <= allowed[soups.ball_joint] + 1e-12).all()
        tightest = max(tightest, float((moved / allowed[soups.ball_joint]).max()))
    assert tightest > 0.3  # a bound, and not a vacuous one


def test_heads_never_rule_out_a_sample_below_the_cut(clearance: MeshClearance) -> None:
    """A sample whose own ball bound is below ``best`` is near, whatever the stride: the
    heads' bounds lowered by the motion since the head are bounds of every sample."""
    assert clearance._compiled is not None
    chain, soups = clearance._compiled
    model, rng = clearance.model, np.random.default_rng(31)
    n, nq = 400, clearance.model.nq
    qs = random_path(model, n, rng)
    centres = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.0], size=(1, 2, 3))
    centres = centres + np.linspace(0, 0.3, n)[:, None, None]
    radii = np.array([0.1, 0.2])
    own = mesh_work(n, 2, nq, 1)
    head_bounds(chain, soups, qs, centres, radii, 1, own)  # every sample is a head
    lowest = own.heads.min(axis=(1, 2))
    for stride in (8, 64, n):
        work = mesh_work(n, 2, nq, stride)
        head_bounds(chain, soups, qs, centres, radii, stride, work)
        levers(chain, soups, qs, work.L)
        for s in range(0, n, 7):
            near_samples(qs, centres, stride, work, lowest[s] + 1e-12)
            assert work.near[s], (stride, s)
        near_samples(qs, centres, stride, work, float(np.median(lowest)))
        assert stride == n or not work.near.all()  # and the heads do rule some out


def random_path(model: pin.Model, n: int, rng: np.random.Generator) -> np.ndarray:
    """n configurations along a wavy joint-space segment inside the limits, (n, nq)."""
    low = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -3.0)
    high = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, 3.0)
    a, b = rng.uniform(low, high, size=(2, model.nq))
    t = np.linspace(0, 1, n)[:, None]
    wave = 0.05 * (high - low) * np.sin(7 * t + rng.uniform(0, 6, model.nq))
    return np.clip(a + t * (b - a) + wave, low, high)


def test_path_minimum_equals_coal_at_every_sample(clearance: MeshClearance) -> None:
    """One and two obstacles, fixed and moving, clear of the arm and inside a link: the same
    sample, link and obstacle as coal at every sample, the value to 1e-12 m, for any stride."""
    model, data = clearance.model, clearance.data
    rng = np.random.default_rng(29)
    signs = set()
    for case in range(8):
        qs = random_path(model, 40, rng)
        # a point of a protected link's mesh at the middle sample: an obstacle there overlaps
        joint = clearance._joints[rng.integers(len(clearance._joints))]
        slot = clearance._joints.index(joint)
        triangles = clearance._joint_triangles[slot]
        corner = triangles[rng.integers(len(triangles))][0]
        pin.forwardKinematics(model, data, qs[20])
        on_mesh = data.oMi[joint].act(corner)
        inside, far = case % 2 == 0, rng.uniform([-1, -1, 0], [1, 1, 1.2])
        start = on_mesh if inside else far
        velocity = rng.normal(size=3) * 0.01 * (case % 4 >= 2)  # [m per sample]
        centres = (start + np.arange(40)[:, None] * velocity)[:, None, :]
        radii = np.array([0.08])
        if case >= 4:  # a second obstacle, somewhere around the arm
            second = rng.uniform([-1, -1, 0], [1, 1, 1.2]) + np.zeros((40, 1, 3))
            centres, radii = np.concatenate([centres, second], axis=1), np.array([0.08, 0.15])
        brute = clearance.min_clearance(qs, centres, radii, exhaustive=True)
        signs.add(brute.distance > 0)
        for stride in (1, 5, 32):
            path = clearance.min_clearance_path(qs, centres, radii, stride=stride)
            assert path.distance == pytest.approx(brute.distance, abs=1e-12), (case, stride)
            assert path[1:4] == brute[1:4], (case, stride)
            assert path.evaluated <= brute.evaluated
    assert signs == {True, False}  # clear and overlapping cases both met


def test_mesh_work_sizes_follow_the_stride() -> None:
    work = mesh_work(100, 2, 6, 32)
    assert work.heads.shape == (4, 2, 6)
    assert work.kept.shape == work.kept_bound.shape == (100 * 2 * 6,)
    assert mesh_work(100, 2, 6, 1).heads.shape == (100, 2, 6)


#: min_clearance_mesh of paper runs (r_o [m], κ1, κ2) → (value [m], sample, link), as the
#: coal branch and bound over every step computed them.
PAPER = {
    (0.2, 10.0, 10.0): (0.1719965983073733, 5674, "forearm_link"),
    (0.4, 5.0, 30.0): (0.3227867089269604, 9255, "forearm_link"),
    (0.6, 40.0, 15.0): (-0.041754617345106215, 5875, "upper_arm_link"),
    (0.15, 100.0, 100.0): (0.21968162083354661, 5675, "forearm_link"),
}


@pytest.mark.slow
def test_paper_runs_keep_their_mesh_clearance() -> None:
    sim = Simulator(Scenario())
    assert sim._meshes is not None
    for (r_o, k1, k2), (value, sample, link) in PAPER.items():
        spec = RunSpec(r_o, k1, k2)
        obstacles = sim.obstacles(r_o)
        run = run_inputs(sim, spec, obstacles)
        done = filtered_run(*run)
        t = sim.reference[0][:done]
        centres = np.stack([o.centres(t) for o in obstacles], axis=1)
        radii = np.array([o.radius for o in obstacles])
        got = sim._meshes.min_clearance_path(run.out.Q[:done], centres, radii)
        assert got.distance == pytest.approx(value, abs=1e-12), spec
        assert (got.sample, got.link) == (sample, link), spec
        assert sim.mesh_clearance(run.out.Q[:done], t, obstacles) == got.distance
