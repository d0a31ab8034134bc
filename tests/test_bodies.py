"""The builtin sphere models cover the real URDF collision meshes; the mesh clearance is exact."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from cbfsweep.core.bodies import (
    PROTECTED_LINKS,
    BodySphere,
    builtin_bodies,
    builtin_urdf,
    protected_links,
    robot_name,
)
from cbfsweep.core.meshes import (
    MeshClearance,
    geometry_triangles,
    link_geometries,
    load_collision,
    point_triangle_distance,
    uncovered_triangles,
)
from cbfsweep.exceptions import ConfigError

ROBOTS = ("ur10", "ur5", "panda")

#: Sphere count per robot and link, as docs/scenario.md gives them.
COUNTS = {
    "ur10": {"upper_arm_link": 15, "forearm_link": 7, "wrist_1_link": 1, "wrist_2_link": 1,
             "wrist_3_link": 1, "ee_link": 0},
    "ur5": {"upper_arm_link": 5, "forearm_link": 5, "wrist_1_link": 1, "wrist_2_link": 1,
            "wrist_3_link": 1, "ee_link": 0},
    "panda": {"panda_link2": 2, "panda_link3": 2, "panda_link4": 3, "panda_link5": 4,
              "panda_link6": 2, "panda_link7": 2, "panda_hand": 3, "panda_leftfinger": 1,
              "panda_rightfinger": 1},
}  # fmt: skip


@dataclass
class Arm:
    model: pin.Model
    data: pin.Data
    geom_model: pin.GeometryModel
    urdf: Path


@pytest.fixture(scope="module", params=ROBOTS)
def arm(request: pytest.FixtureRequest) -> tuple[str, Arm]:
    urdf = builtin_urdf(request.param)
    model = pin.buildModelFromUrdf(str(urdf))
    return request.param, Arm(model, model.createData(), load_collision(model, urdf), urdf)


def configurations(model: pin.Model, count: int, seed: int) -> list[np.ndarray]:
    """The zero configuration, then ``count`` uniform draws within the joint limits."""
    rng = np.random.default_rng(seed)
    low = np.maximum(model.lowerPositionLimit, -math.pi)
    high = np.minimum(model.upperPositionLimit, math.pi)
    return [np.zeros(model.nq)] + [rng.uniform(low, high) for _ in range(count)]


def world_triangles(arm: Arm, links: tuple[str, ...]) -> np.ndarray:
    """Every collision triangle of the links, placed by the geometry's parent joint (n, 3, 3)."""
    parts = []
    for link in links:
        for i in link_geometries(arm.model, arm.geom_model, link):
            obj = arm.geom_model.geometryObjects[i]
            pose = arm.data.oMi[obj.parentJoint] * obj.placement
            parts.append(geometry_triangles(obj) @ pose.rotation.T + pose.translation)
    return np.concatenate(parts)


def world_spheres(arm: Arm, bodies: tuple[BodySphere, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Sphere centres (m, 3) placed by their frame, and radii (m,)."""
    centres = [arm.data.oMf[arm.model.getFrameId(b.frame)].act(np.array(b.offset)) for b in bodies]
    return np.array(centres), np.array([b.radius for b in bodies])


def outside(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Mask of the points in no sphere."""
    gaps = np.linalg.norm(points[:, None, :] - centres[None], axis=-1) - radii[None]
    return np.asarray(gaps.min(axis=1) > 1e-9)


def test_body_sphere_validation() -> None:
    assert BodySphere("tool0", (0, 0, 0.1), 0.05).offset == (0.0, 0.0, 0.1)
    for offset, radius in [((0, 0), 0.1), ((0, math.nan, 0), 0.1), ((0, 0, 0), 0.0),
                           ((0, 0, 0), -1.0), ((0, 0, 0), math.inf)]:  # fmt: skip
        with pytest.raises(ConfigError):
            BodySphere("tool0", offset, radius)  # type: ignore[arg-type]


def test_unknown_robot_lists_the_available_ones() -> None:
    with pytest.raises(ConfigError, match="available: ur10, ur5, panda"):
        builtin_bodies("kuka")


def test_robot_name_by_file_name(arm: tuple[str, Arm]) -> None:
    name, model_arm = arm
    assert robot_name(model_arm.urdf) == name
    assert robot_name(Path("/somewhere/else/robot.urdf")) is None


def test_frames_exist_and_counts_match_the_docs(arm: tuple[str, Arm]) -> None:
    name, model_arm = arm
    bodies = builtin_bodies(name)
    for body in bodies:
        assert model_arm.model.existFrame(body.frame), body.frame
        assert body.frame in protected_links(name)
    counts = {link: sum(b.frame == link for b in bodies) for link in PROTECTED_LINKS[name]}
    assert counts == COUNTS[name]


def test_numbers_are_whole_millimetres(arm: tuple[str, Arm]) -> None:
    for body in builtin_bodies(arm[0]):
        for x in (*body.offset, body.radius):
            assert abs(x * 1000 - round(x * 1000)) < 1e-9


@pytest.mark.slow
def test_every_vertex_and_triangle_is_covered(arm: tuple[str, Arm]) -> None:
    name, model_arm = arm
    bodies = builtin_bodies(name)
    for q in configurations(model_arm.model, 5, seed=11):
        pin.framesForwardKinematics(model_arm.model, model_arm.data, q)
        triangles = world_triangles(model_arm, PROTECTED_LINKS[name])
        centres, radii = world_spheres(model_arm, bodies)
        assert not outside(triangles.reshape(-1, 3), centres, radii).any()
        # Stronger: every point of every triangle (proof by subdivision).
        assert len(uncovered_triangles(triangles, centres, radii)) == 0


def test_each_link_is_covered_by_the_spheres_on_its_joint(arm: tuple[str, Arm]) -> None:
    """What MeshClearance's per-joint bound needs (ee_link: the wrist_3_link sphere)."""
    name, model_arm = arm
    bodies = builtin_bodies(name)
    pin.framesForwardKinematics(model_arm.model, model_arm.data, np.zeros(model_arm.model.nq))
    joint_of = {b: model_arm.model.frames[model_arm.model.getFrameId(b.frame)].parentJoint
                for b in bodies}  # fmt: skip
    for link in PROTECTED_LINKS[name]:
        joint = model_arm.model.frames[model_arm.model.getFrameId(link)].parentJoint
        mine = tuple(b for b in bodies if joint_of[b] == joint)
        centres, radii = world_spheres(model_arm, mine)
        triangles = world_triangles(model_arm, (link,))
        assert len(uncovered_triangles(triangles, centres, radii)) == 0, link


def test_a_shrunk_model_fails_the_cover(arm: tuple[str, Arm]) -> None:
    name, model_arm = arm
    pin.framesForwardKinematics(model_arm.model, model_arm.data, np.zeros(model_arm.model.nq))
    triangles = world_triangles(model_arm, PROTECTED_LINKS[name])
    centres, radii = world_spheres(model_arm, builtin_bodies(name))
    assert outside(triangles.reshape(-1, 3), centres, radii - 0.002).any()
    # Each sphere is needed... the model without the last one leaves part of the surface bare.
    assert len(uncovered_triangles(triangles, centres[:-1], radii[:-1])) > 0


# --- The true mesh clearance ---------------------------------------------------------------


@pytest.fixture(scope="module")
def ur10() -> tuple[Arm, MeshClearance]:
    urdf = builtin_urdf("ur10")
    model = pin.buildModelFromUrdf(str(urdf))
    arm = Arm(model, model.createData(), load_collision(model, urdf), urdf)
    return arm, MeshClearance(model, urdf, PROTECTED_LINKS["ur10"])


def joint_line(n: int) -> np.ndarray:
    """n configurations along a joint-space line from the default start pose q0, (n, 6)."""
    start = np.array([0.0, -0.3, 0.3, 0.0, math.pi / 2, 0.0])
    end = np.array([1.6, -0.6, 0.9, -1.2, -1.57, 0.4])
    return start + np.linspace(0, 1, n)[:, None] * (end - start)


def exact_distance(arm: Arm, q: np.ndarray, centre: np.ndarray, radius: float) -> float:
    """Point-to-triangle brute force: min over protected triangles of dist(c, T) − r."""
    pin.framesForwardKinematics(arm.model, arm.data, q)
    triangles = world_triangles(arm, PROTECTED_LINKS["ur10"])
    return float(point_triangle_distance(centre[None], triangles)[0]) - radius


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
def test_branch_and_bound_equals_brute_force(ur10: tuple[Arm, MeshClearance]) -> None:
    arm, clearance = ur10
    qs = joint_line(300)
    pin.framesForwardKinematics(arm.model, arm.data, qs[150])
    elbow = arm.data.oMf[arm.model.getFrameId("forearm_link")].translation
    fixed = np.broadcast_to(elbow + np.array([0.3, 0.2, 0.1]), (300, 3))
    moving = elbow + np.linspace([-0.6, 0.5, 0.0], [0.6, 0.5, 0.2], 300)
    centres = np.stack([fixed, moving], axis=1)
    radii = np.array([0.2, 0.1])
    bounded = clearance.min_clearance(qs, centres, radii)
    brute = clearance.min_clearance(qs, centres, radii, exhaustive=True)
    assert brute.evaluated == 600 * 6  # every sample, obstacle and geometry
    assert bounded.evaluated < 200
    assert bounded[:4] == brute[:4]
    expected = exact_distance(arm, qs[brute.sample], centres[brute.sample, brute.obstacle],
                              radii[brute.obstacle])  # fmt: skip
    assert bounded.distance == pytest.approx(expected, abs=1e-9)
    # The compiled path: the same triple, the value to rounding (point-triangle, not coal).
    path = clearance.min_clearance_path(qs, centres, radii)
    assert path[1:4] == brute[1:4]
    assert path.distance == pytest.approx(brute.distance, abs=1e-12)
    assert path.evaluated < 200
    # The bound is a lower bound at every (sample, obstacle) pair.
    bounds = clearance.sphere_bounds(qs, centres, radii)
    for s in range(0, 300, 37):
        for j in range(2):
            one = clearance.min_clearance(qs[s : s + 1], centres[s : s + 1, j : j + 1],
                                          radii[j : j + 1], exhaustive=True)  # fmt: skip
            assert bounds[s, j] <= one.distance + 1e-12


def test_an_obstacle_in_the_forearm_gives_a_negative_distance(
    ur10: tuple[Arm, MeshClearance],
) -> None:
    arm, clearance = ur10
    q = joint_line(1)[0]
    pin.framesForwardKinematics(arm.model, arm.data, q)
    centre = arm.data.oMf[arm.model.getFrameId("forearm_link")].act(np.array([0.0, 0.0, 0.3]))
    result = clearance.min_clearance(q[None], centre[None, None], np.array([0.1]))
    assert result.distance < -0.03
    assert result.link == "forearm_link"
    # coal computes a penetration by EPA, to about 1e-7 m.
    assert result.distance == pytest.approx(exact_distance(arm, q, centre, 0.1), abs=1e-6)


def test_a_far_obstacle_gives_the_expected_distance(ur10: tuple[Arm, MeshClearance]) -> None:
    arm, clearance = ur10
    q = joint_line(1)[0]
    pin.framesForwardKinematics(arm.model, arm.data, q)
    centre = arm.data.oMf[arm.model.getFrameId("tool0")].translation + np.array([0.8, 0.6, 0.5])
    result = clearance.min_clearance(q[None], centre[None, None], np.array([0.2]))
    vertices = world_triangles(arm, PROTECTED_LINKS["ur10"]).reshape(-1, 3)
    nearest_vertex = np.linalg.norm(vertices - centre, axis=1).min() - 0.2
    assert 0.5 < result.distance <= nearest_vertex
    assert result.distance == pytest.approx(exact_distance(arm, q, centre, 0.2), abs=1e-9)


def test_mesh_clearance_refuses_bad_input(ur10: tuple[Arm, MeshClearance]) -> None:
    arm, clearance = ur10
    qs = joint_line(3)
    with pytest.raises(ConfigError, match="centres must have shape"):
        clearance.min_clearance(qs, np.zeros((3, 2, 3)), np.array([0.1]))
    with pytest.raises(ConfigError, match="qs must have shape"):
        clearance.min_clearance(qs[:, :5], np.zeros((3, 1, 3)), np.array([0.1]))
    with pytest.raises(ConfigError, match="radius"):
        clearance.min_clearance(qs, np.zeros((3, 1, 3)), np.array([0.0]))
    with pytest.raises(ConfigError, match=r"links with one: .*forearm_link"):
        MeshClearance(arm.model, arm.urdf, ["tool0"])


def test_any_urdf_falls_back_to_one_ball_per_geometry(
    ur10: tuple[Arm, MeshClearance], tmp_path: Path
) -> None:
    arm, clearance = ur10
    copy = tmp_path / "my_arm.urdf"  # not recognised as a builtin robot
    copy.write_text(arm.urdf.read_text())
    other = MeshClearance(arm.model, copy, PROTECTED_LINKS["ur10"])
    qs = joint_line(200)
    centres = np.broadcast_to(np.array([0.5, 0.6, 0.4]), (200, 1, 3))
    radii = np.array([0.15])
    expected = clearance.min_clearance(qs, centres, radii)
    assert other.min_clearance(qs, centres, radii)[:4] == expected[:4]
    path = other.min_clearance_path(qs, centres, radii)
    assert path[1:4] == expected[1:4]
    assert path.distance == pytest.approx(expected.distance, abs=1e-12)


@pytest.mark.slow  # over 2 s of the fast loop's time (make test runs it)
def test_point_triangle_distance_matches_dense_sampling() -> None:
    rng = np.random.default_rng(5)
    triangles = rng.normal(size=(40, 3, 3))
    points = rng.normal(size=(60, 3)) * 2
    exact = point_triangle_distance(points, triangles)
    uv = rng.random((20000, 2))
    flip = uv.sum(axis=1) > 1
    uv[flip] = 1 - uv[flip]
    a, b, c = triangles[:, 0, None], triangles[:, 1, None], triangles[:, 2, None]
    samples = (a + (b - a) * uv[None, :, :1] + (c - a) * uv[None, :, 1:]).reshape(-1, 3)
    sampled = np.array([np.linalg.norm(samples - p, axis=1).min() for p in points])
    assert (exact <= sampled + 1e-12).all()  # no sample is nearer than the exact closest point
    assert (sampled - exact).max() < 0.03  # and dense samples come close to it
    # On a triangle's plane, inside it: zero; beyond a corner: the distance to that corner.
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    inside = point_triangle_distance(np.array([[0.2, 0.2, 0.0]]), tri)[0]
    assert inside == pytest.approx(0, abs=1e-15)
    assert point_triangle_distance(np.array([[2.0, -1.0, 0.0]]), tri)[0] == pytest.approx(2**0.5)


def test_a_triangle_whose_corners_are_covered_may_still_stick_out() -> None:
    # Two unit balls 3 apart: a long thin triangle from one to the other has its corners in
    # the balls and its middle in neither; the vertex check passes, the proof does not.
    centres = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    radii = np.array([1.0, 1.0])
    triangle = np.array([[[0.0, 0, 0], [3.0, 0, 0], [0.0, 0.1, 0]]])
    assert not outside(triangle[0], centres, radii).any()
    assert list(uncovered_triangles(triangle, centres, radii)) == [0]
    assert len(uncovered_triangles(triangle, centres, np.array([1.6, 1.6]))) == 0


def test_mesh_scale_is_applied_to_the_triangles(tmp_path: Path) -> None:
    urdf = builtin_urdf("ur10")
    mesh = 'collision/forearm.stl"'
    text = urdf.read_text()
    assert text.count(mesh) == 1
    scaled = tmp_path / "scaled.urdf"
    scaled.write_text(text.replace(mesh, mesh + ' scale="2 2 2"'))
    model = pin.buildModelFromUrdf(str(urdf))
    plain_geom, scaled_geom = load_collision(model, urdf), load_collision(model, scaled)
    (i,) = link_geometries(model, plain_geom, "forearm_link")
    plain = geometry_triangles(plain_geom.geometryObjects[i])
    (i,) = link_geometries(model, scaled_geom, "forearm_link")
    assert np.allclose(geometry_triangles(scaled_geom.geometryObjects[i]), 2 * plain)


def test_an_edited_urdf_of_a_builtin_name_does_not_use_the_builtin_spheres(
    ur10: tuple[Arm, MeshClearance], tmp_path: Path
) -> None:
    arm, _ = ur10
    edited = tmp_path / "ur10_robot.urdf"
    mesh = 'collision/forearm.stl"'
    edited.write_text(arm.urdf.read_text().replace(mesh, mesh + ' scale="2 2 2"'))
    assert robot_name(edited) == "ur10"
    bigger = MeshClearance(arm.model, edited, PROTECTED_LINKS["ur10"])
    qs = joint_line(50)
    centres = np.broadcast_to(np.array([0.9, 0.5, 0.9]), (50, 1, 3))
    radii = np.array([0.1])
    brute = bigger.min_clearance(qs, centres, radii, exhaustive=True)
    assert bigger.min_clearance(qs, centres, radii)[:4] == brute[:4]
    path = bigger.min_clearance_path(qs, centres, radii)
    assert path[1:4] == brute[1:4]
    assert path.distance == pytest.approx(brute.distance, abs=1e-12)
    assert len(bigger._ball_radius) == 6  # one ball per geometry, not the 24 builtin spheres
