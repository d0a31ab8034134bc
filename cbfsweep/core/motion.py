"""The desired motion of a scenario, built once per simulator: q_d, q̇_d, q̈_d at any times.

:func:`build_motion` turns a :class:`~cbfsweep.core.motion_spec.MotionSpec` into a
:class:`Motion`:

- ``sweep``: today's quintic of one joint (:func:`cbfsweep.core.trajectory.desired_joint_motion`);
- ``waypoints``: the via points, joined by the waypoint rule
  (:func:`cbfsweep.core.knot_path.waypoint_path`);
- ``cartesian``: damped least-squares IK (:mod:`cbfsweep.core.ik`) of each point and of points
  in between, warm-started along the path, then joined as waypoints;
- ``file``: the file's rows (:mod:`cbfsweep.core.motion_file`) joined by quintic segments,
  with the file's velocities and accelerations or those of a quintic spline through its q.

Every motion starts at its first point at t = 0 and holds its last point after its end
(:attr:`Motion.duration`): q̇_d = q̈_d = 0 there. The phase of an obstacle placed by ``phase``
is the time phase · duration. A motion other than the sweep is checked against the robot's
joint count and its position and velocity limits at every control step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..exceptions import ConfigError
from .config import Scenario
from .ik import cartesian_path
from .knot_path import KnotPath, waypoint_path
from .motion_file import file_path
from .robot import Robot
from .trajectory import Reference, control_times, desired_joint_motion

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Motion:
    """A scenario's desired motion (the module docstring).

    Attributes:
        kind: The spec's kind.
        duration: Time of its last point [s] (the sweep's ``t_move``).
        path: Its knots (None: the sweep, evaluated by ``desired_joint_motion``).
        scenario: The scenario (the sweep's fields).
        ik_seconds: Wall time spent in the IK [s] (cartesian; else 0).
    """

    kind: str
    duration: float
    path: KnotPath | None
    scenario: Scenario
    ik_seconds: float = 0.0

    def at(self, t: Array) -> Reference:
        """q_d, q̇_d, q̈_d at times ``t`` [s], shape (N,) -> each (N, nq)."""
        if self.path is None:
            return desired_joint_motion(self.scenario, t)
        return self.path.at(t)

    @property
    def start(self) -> Array:
        """q_d(0) [rad], shape (nq,): where every run starts, at rest."""
        if self.path is None:
            return np.asarray(self.scenario.q0, dtype=float)
        return np.array(self.path.q[0])

    def phase_time(self, phase: float) -> float:
        """The time [s] of ``phase`` ∈ [0, 1] of the motion: phase · duration."""
        return phase * self.duration


def check_limits(motion: Motion, robot: Robot, t: Array) -> None:
    """Refuse, in one line, a motion whose q_d leaves the URDF position limits or whose q̇_d
    passes the velocity limits at a time of ``t`` [s], shape (N,)."""
    ref = motion.at(t)
    lower = np.asarray(robot.model.lowerPositionLimit, dtype=float)
    upper = np.asarray(robot.model.upperPositionLimit, dtype=float)
    names = robot.joint_names
    tol = 1e-9
    checks = (
        (ref.q < lower - tol, ref.q, "its position", "rad", lower, "lower position limit"),
        (ref.q > upper + tol, ref.q, "its position", "rad", upper, "upper position limit"),
        (np.abs(ref.v) > robot.limits.velocity + tol, np.abs(ref.v), "a speed", "rad/s",
         robot.limits.velocity, "velocity limit"),
    )  # fmt: skip
    for bad, values, what, unit, limit, label in checks:
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ConfigError(
                f"{motion.kind} motion: joint {j + 1} ({names[j]}) reaches {what} of "
                f"{values[i, j]:.6g} {unit} at t = {t[i]:.6g} s, beyond its {label} "
                f"{limit[j]:.6g} {unit}"
            )


def build_motion(scenario: Scenario, robot: Robot) -> Motion:
    """The :class:`Motion` of ``scenario`` on ``robot`` (cartesian: its IK, once).

    Raises:
        ConfigError: A joint count other than the robot's, a Cartesian point the IK cannot
            reach, a bad motion file, a motion past t_end, or a limit passed (one line).
    """
    spec = scenario.motion
    if spec.kind == "sweep":
        return Motion("sweep", scenario.t_move, None, scenario)
    nq = robot.model.nq
    ik_seconds = 0.0
    if spec.kind == "waypoints":
        q = np.asarray(spec.q, dtype=float)
        if q.shape[1] != nq:
            raise ConfigError(
                f"waypoints motion: q holds {q.shape[1]} joint values per point; the robot has "
                f"{nq} joints ({', '.join(robot.joint_names)})"
            )
        path = waypoint_path(np.asarray(spec.t) * spec.time_scale, q)
    elif spec.kind == "cartesian":
        path, ik_seconds = cartesian_path(scenario, robot)
    else:
        path = file_path(spec, robot)
        default = Scenario.__dataclass_fields__["q0"].default
        if scenario.q0 != default and not np.array_equal(scenario.q0, path.q[0]):
            raise ConfigError(
                "q0 differs from the motion file's first row, which is where the motion "
                "starts: leave q0 out"
            )
    motion = Motion(spec.kind, float(path.t[-1]), path, scenario, ik_seconds)
    if motion.duration > scenario.t_end:
        raise ConfigError(
            f"{spec.kind} motion ends at {motion.duration:g} s, after t_end ({scenario.t_end:g} s)"
        )
    check_limits(motion, robot, control_times(scenario))
    return motion


__all__ = ["Motion", "build_motion", "check_limits"]
