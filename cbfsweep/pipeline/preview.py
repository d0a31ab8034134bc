"""The setup of a scenario before any sweep: the nominal tool path against the obstacles.

No simulation and no filter: forward kinematics of the reference motion q_ref(t) over
[0, t_end] (the simulator's motion, :class:`cbfsweep.core.motion.Motion`), and the obstacles exactly
as a run places them (:meth:`cbfsweep.core.simulate.Simulator.obstacles`), with obstacle 0 of
radius r_o. Per obstacle j of radius r_j, centre c_j(t):

- the start pose's clearance: of the tool sphere, |p_ee(q0) − c_j(0)| − r_j − r_ee, and, when
  the scenario protects the arm (``bodies`` other than ``"ee"``), of its closest protected
  sphere, min_i |p_i(q0) − c_j(0)| − r_i − r_j (body 0, the tool sphere, among them): the
  clearances a run sees at its first step;
- its closest approach to the nominal path, d_j = min_t |p_ee(q_ref(t)) − c_j(t)| [m] (centre to
  tool point, at the same time t for a moving obstacle), and the time t_j of it.

Two warnings: an obstacle whose d_j exceeds r_j + :data:`FAR_MARGIN` never comes near the path,
so every gain pair passes it alike and the sweep learns nothing; a start clearance below
:data:`NEAR_START` leaves the filter no room from the first step (at or below r_pad every run is
refused, :meth:`~cbfsweep.core.simulate.Simulator.check`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..core.barriers import MovingSphere
from ..core.config import Scenario, read_toml, scenario_hash
from ..core.simulate import Simulator
from ..exceptions import ConfigError
from .grids import grid_from_file

Array = npt.NDArray[np.float64]

#: An obstacle whose closest approach stays beyond its radius plus this [m] is "far".
FAR_MARGIN = 0.3
#: A start clearance below this [m] is "near".
NEAR_START = 0.05
#: The obstacle radius r_o [m] a preview uses when none is given (``simulate``'s default), or
#: the radius nearest it of a scenario file's grid (:func:`file_radius`) or of a report's runs.
DEFAULT_R_O = 0.2
#: The arm poses drawn, as fractions of the motion's duration (the sweep's t_move): start,
#: middle, end.
POSE_FRACTIONS = (0.0, 0.5, 1.0)
#: Golden-section steps that refine a sampled closest approach (bracket 2 dt → 1e-15 s).
_REFINE_STEPS = 64


@dataclass(frozen=True)
class ObstaclePreview:
    """One obstacle against the start pose and the nominal path.

    Attributes:
        index: Its index j in the scenario (0 is the swept one, radius r_o).
        radius: r_j [m].
        centre: c_j(0), its centre at t = 0 [m], 3 floats.
        velocity: Its constant velocity [m/s], 3 floats.
        start_clearance: |p_ee(q0) − c_j(0)| − r_j − r_ee [m].
        start_clearance_arm: min over the protected spheres i of |p_i(q0) − c_j(0)| − r_i − r_j
            [m]; None when the scenario protects the end effector only.
        start_closest_body: The sphere of ``start_clearance_arm``; None with it.
        approach_distance: d_j = min_t |p_ee(q_ref(t)) − c_j(t)| [m].
        approach_time: The t of d_j [s].
        approach_point: p_ee(q_ref(t_j)) [m], 3 floats.
        warnings: Why this obstacle may make a poor sweep (empty: none).
    """

    index: int
    radius: float
    centre: tuple[float, float, float]
    velocity: tuple[float, float, float]
    start_clearance: float
    start_clearance_arm: float | None
    start_closest_body: str | None
    approach_distance: float
    approach_time: float
    approach_point: tuple[float, float, float]
    warnings: tuple[str, ...]

    @property
    def moving(self) -> bool:
        return any(self.velocity)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of every attribute."""
        return {
            "index": self.index,
            "radius": self.radius,
            "moving": self.moving,
            "centre": list(self.centre),
            "velocity": list(self.velocity),
            "start_clearance": self.start_clearance,
            "start_clearance_arm": self.start_clearance_arm,
            "start_closest_body": self.start_closest_body,
            "approach_distance": self.approach_distance,
            "approach_time": self.approach_time,
            "approach_point": list(self.approach_point),
            "warnings": list(self.warnings),
        }


@dataclass(frozen=True)
class ArmPose:
    """The arm at one time of the nominal motion.

    Attributes:
        t: Time [s].
        spheres: Centres of the protected spheres [m], shape (bodies, 3).
        chain: The joint origins, base to tip, then the tool point [m], shape (joints + 1, 3).
    """

    t: float
    spheres: Array
    chain: Array


@dataclass(frozen=True)
class Preview:
    """A scenario's setup: what :func:`preview_scenario` computes.

    Attributes:
        scenario: The scenario. scenario_hash: Its hash. r_o: Obstacle 0's radius [m].
        t: Sample times of the nominal path [s], shape (n,): every control step and t_end.
        path: p_ee(q_ref(t)) [m], shape (n, 3).
        centres: c_j(t) of every obstacle [m], shape (n, obstacles, 3).
        obstacles: Per obstacle, :class:`ObstaclePreview`.
        poses: The arm at :data:`POSE_FRACTIONS` of the motion.
        body_names: The protected spheres' names (body 0: the tool sphere).
        body_radii: Their radii [m], shape (bodies,).
    """

    scenario: Scenario
    scenario_hash: str
    r_o: float
    t: Array
    path: Array
    centres: Array
    obstacles: tuple[ObstaclePreview, ...]
    poses: tuple[ArmPose, ...]
    body_names: tuple[str, ...]
    body_radii: Array

    @property
    def protects_arm(self) -> bool:
        """Whether the filter protects spheres besides the tool's."""
        return self.scenario.bodies != "ee"

    @property
    def warnings(self) -> list[str]:
        """Every obstacle's warnings, obstacle by obstacle."""
        return [w for o in self.obstacles for w in o.warnings]

    def as_dict(self) -> dict[str, Any]:
        """The numbers of the preview as a JSON-able dict (not the sampled path)."""
        return {
            "scenario_hash": self.scenario_hash,
            "r_o": self.r_o,
            "r_ee": self.scenario.r_ee,
            "t_end": self.scenario.t_end,
            "protects_arm": self.protects_arm,
            "start_point": self.path[0].tolist(),
            "obstacles": [o.as_dict() for o in self.obstacles],
            "warnings": self.warnings,
        }


def _tool_points(sim: Simulator, t: Array) -> Array:
    """p_ee(q_ref(t)) [m], shape (len(t), 3), for times ``t`` [s], shape (n,)."""
    return sim.robot.positions(sim.motion.at(t).q)


def _distance(sim: Simulator, obstacle: MovingSphere, t: float) -> float:
    """|p_ee(q_ref(t)) − c(t)| [m]."""
    point = _tool_points(sim, np.array([t]))[0]
    return float(np.linalg.norm(point - np.asarray(obstacle.centre_at(t))))


def closest_approach(
    sim: Simulator, obstacle: MovingSphere, t: Array, path: Array
) -> tuple[float, float]:
    """(d, t*): min over t of |p_ee(q_ref(t)) − c(t)| [m] and where [s].

    The minimum of the samples (``t`` [s], shape (n,), increasing; ``path`` their tool points
    [m], shape (n, 3)) is refined by golden-section search between the neighbouring samples;
    the obstacle's own time t0 (the path point a ``phase`` obstacle is placed at) is a candidate
    too, so an obstacle placed on the path at t0 gets d = 0 there.
    """
    gaps = np.linalg.norm(path - obstacle.centres(t), axis=1)
    k = int(np.argmin(gaps))
    best = (float(gaps[k]), float(t[k]))
    lo, hi = float(t[max(k - 1, 0)]), float(t[min(k + 1, len(t) - 1)])
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fa, fb = _distance(sim, obstacle, a), _distance(sim, obstacle, b)
    for _ in range(_REFINE_STEPS):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - ratio * (hi - lo)
            fa = _distance(sim, obstacle, a)
        else:
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = _distance(sim, obstacle, b)
    candidates = [best, (fa, a), (fb, b)]
    if t[0] <= obstacle.t0 <= t[-1]:
        candidates.append((_distance(sim, obstacle, obstacle.t0), obstacle.t0))
    return min(candidates)


def _start_clearances(
    sim: Simulator, obstacle: MovingSphere
) -> tuple[float, float | None, str | None]:
    """The tool sphere's clearance at q0 and, when the arm is protected, its closest sphere's."""
    q0 = sim.motion.start
    points = np.array(sim.robot.frame_positions(q0, [b.frame_id for b in sim.bodies]))
    radii = np.array([b.radius for b in sim.bodies])
    gaps = np.linalg.norm(points - np.asarray(obstacle.centre_at(0.0)), axis=1)
    clearance = gaps - radii - obstacle.radius
    tool = float(clearance[0])
    if sim.scenario.bodies == "ee":
        return tool, None, None
    i = int(np.argmin(clearance))
    return tool, float(clearance[i]), sim.bodies[i].name


def _warnings(j: int, sim: Simulator, o: ObstaclePreview) -> tuple[str, ...]:
    """Why obstacle ``j`` may make a poor sweep: never near the path, or near the start."""
    out = []
    if o.approach_distance > o.radius + FAR_MARGIN:
        out.append(
            f"obstacle {j} never comes within its radius + {FAR_MARGIN:g} m of the nominal "
            f"path (closest: {o.approach_distance:.3f} m from its centre at "
            f"t = {o.approach_time:.2f} s, radius {o.radius:g} m): the sweep would learn nothing"
        )
    near = [(o.start_clearance, "the tool sphere")]
    if o.start_clearance_arm is not None and o.start_closest_body != sim.bodies[0].name:
        near.append((o.start_clearance_arm, f"body {o.start_closest_body}"))
    for clearance, what in near:
        if clearance < NEAR_START:
            refused = (
                f"; at most r_pad = {sim.scenario.r_pad:g} m: every run is refused"
                if clearance <= sim.scenario.r_pad
                else ""
            )
            out.append(
                f"the start pose is within {NEAR_START * 100:g} cm of obstacle {j}: "
                f"{what} clears it by {clearance:.3f} m{refused}"
            )
    return tuple(out)


def _pose(sim: Simulator, t: float) -> ArmPose:
    """The protected spheres and the joint origins at q_ref(t)."""
    q = sim.motion.at(np.array([t])).q[0]
    robot = sim.robot
    spheres = np.array(robot.frame_positions(q, [b.frame_id for b in sim.bodies]))
    joints = [robot.data.oMi[j].translation.copy() for j in range(1, robot.model.njoints)]
    chain = np.array([*joints, robot.data.oMf[robot.frame_id].translation.copy()])
    return ArmPose(t, spheres, chain)


def check_radius(r_o: float) -> float:
    """``r_o`` as a float if it is a finite positive radius [m].

    Raises:
        ConfigError: Naming the field ``r_o``.
    """
    if isinstance(r_o, bool) or not isinstance(r_o, (int, float)) or not math.isfinite(r_o):
        raise ConfigError(f"{{r_o}} must be a finite number [m], got {r_o!r}", field="r_o")
    if r_o <= 0.0:
        raise ConfigError(f"{{r_o}} must be a positive radius [m], got {r_o!r}", field="r_o")
    return float(r_o)


def nearest_radius(radii: Sequence[float]) -> float:
    """Of ``radii`` [m] (not empty), the one nearest :data:`DEFAULT_R_O`."""
    values = np.asarray(sorted(set(radii)), dtype=float)
    return float(values[np.argmin(np.abs(values - DEFAULT_R_O))])


def file_radius(path: Path | str | None) -> float:
    """The r_o [m] a preview of a scenario file uses: of its ``[grid]`` radii, the one nearest
    :data:`DEFAULT_R_O`; without a file or a ``[grid]`` table, :data:`DEFAULT_R_O`.

    Raises:
        ConfigError: The file cannot be read, or its ``[grid]`` table is invalid.
    """
    if path is None or "grid" not in read_toml(path):
        return DEFAULT_R_O
    return nearest_radius(grid_from_file(path).radii)


def preview_scenario(
    scenario: Scenario, r_o: float = DEFAULT_R_O, simulator: Simulator | None = None
) -> Preview:
    """The preview of ``scenario`` with obstacle 0 of radius ``r_o`` [m].

    Args:
        scenario: The scenario.
        r_o: Obstacle 0's radius [m], > 0.
        simulator: A simulator of ``scenario`` already built (its robot and spheres); default:
            one is built (loads the robot, simulates nothing).

    Raises:
        ConfigError: ``r_o`` is not a positive radius, or the scenario's robot cannot be built.
    """
    r_o = check_radius(r_o)
    sim = simulator if simulator is not None else Simulator(scenario)
    t = np.append(sim.reference[0], scenario.t_end)
    path = sim.desired_path
    spheres = sim.obstacles(r_o)
    obstacles = []
    for j, sphere in enumerate(spheres):
        distance, t_min = closest_approach(sim, sphere, t, path)
        tool, arm, body = _start_clearances(sim, sphere)
        point = _tool_points(sim, np.array([t_min]))[0]
        draft = ObstaclePreview(
            j, sphere.radius, sphere.centre_at(0.0), sphere.velocity, tool, arm, body,
            distance, t_min, (float(point[0]), float(point[1]), float(point[2])), (),
        )  # fmt: skip
        obstacles.append(dataclasses.replace(draft, warnings=_warnings(j, sim, draft)))
    moments = [f * sim.motion.duration for f in POSE_FRACTIONS]
    return Preview(
        scenario=scenario,
        scenario_hash=scenario_hash(scenario),
        r_o=r_o,
        t=t,
        path=path,
        centres=np.stack([s.centres(t) for s in spheres], axis=1),
        obstacles=tuple(obstacles),
        poses=tuple(_pose(sim, m) for m in moments),
        body_names=tuple(b.name for b in sim.bodies),
        body_radii=np.array([b.radius for b in sim.bodies]),
    )


__all__ = [
    "DEFAULT_R_O",
    "FAR_MARGIN",
    "NEAR_START",
    "POSE_FRACTIONS",
    "ArmPose",
    "ObstaclePreview",
    "Preview",
    "check_radius",
    "closest_approach",
    "file_radius",
    "nearest_radius",
    "preview_scenario",
]
