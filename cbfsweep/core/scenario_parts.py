"""The parts of a scenario: its limits and names, the number checks, the robots' defaults,
and the obstacle and body specs (:class:`ObstacleSpec`, :class:`BodySpec`) read from their tables.

:class:`~cbfsweep.core.scenario.Scenario` is built from them; every name is importable from
:mod:`cbfsweep.core.config`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..exceptions import ConfigError, refuse_unknown_keys

INTEGRATORS = ("semi-implicit-euler", "rk4")

#: ``qp_metric`` values: the filter minimises |τ_qp|² (the paper's) or τ_qpᵀ M⁻¹ τ_qp.
IDENTITY = "identity"
INERTIA = "inertia"
QP_METRICS = (IDENTITY, INERTIA)

#: Most memory the arrays of one run may take [bytes]; a scenario needing more is refused.
MAX_RUN_BYTES = 2**30


def run_memory_bytes(steps: float, nq: int) -> float:
    """Memory [bytes] of the arrays :meth:`cbfsweep.core.simulate.Simulator.run` allocates.

    Per control step: the reference (t, q_d, v_d, a_d: 1 + 3 nq floats), the desired path (3),
    the feedforward (nq), the logged p (3), v, q, τ, τ_qp, g (5 nq), h (1) and a 1-byte QP
    status: (9 nq + 8) float64 + 1 byte. The stored trajectory (every ``log_every``-th step)
    is smaller than any of these.
    """
    return (steps + 1) * (8.0 * (9 * nq + 8) + 1.0)


def _finite(name: str, value: float, *, positive: bool = False, unit: str = "") -> None:
    label = f"{name} [{unit}]" if unit else name
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{label} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{label} must be a finite number, got {value!r}")
    if positive and value <= 0.0:
        raise ConfigError(f"{label} must be positive, got {value!r}")


#: Values of ``Scenario.bodies`` that name a sphere model (else a tuple of body spheres).
BODY_MODES = ("ee", "arm")
#: Robots of example-robot-data that ``Scenario.robot`` can name.
ROBOTS = ("ur10", "ur5", "panda")
#: The Panda's finger joints: not part of the arm, so held at τ_qp = 0 on a Panda unless
#: ``locked_joints`` names other joints (or none: ``locked_joints = []``).
PANDA_FINGERS = ("panda_finger_joint1", "panda_finger_joint2")
#: What ``robot = NAME`` sets for each field a scenario file leaves out, where that differs
#: from the UR10's value (docs/scenario.md, "The Panda"): the tool point of the hand; the
#: base joint turns 2.4 rad from −1.2 rad (within its ±2.90 rad limit), so the tool point
#: sweeps a horizontal arc 0.48 m from the base axis at z = 0.41 m, through obstacle 0 at
#: the arc's middle; the whole arm's spheres are protected, the fingers are locked and the
#: filter minimises τ_qpᵀ M⁻¹ τ_qp.
ROBOT_DEFAULTS: dict[str, dict[str, Any]] = {
    "panda": {
        "frame": "panda_hand_tcp",
        "q0": (-1.2, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, 0.02, 0.02),
        "sweep_joint": 0,
        "sweep_angle": 2.4,
        "bodies": "arm",
        "locked_joints": PANDA_FINGERS,
        "qp_metric": INERTIA,
    },
}


def _robot_defaults(robot: str, motion: Any) -> dict[str, Any]:
    """:data:`ROBOT_DEFAULTS` of ``robot`` for a scenario of ``motion`` (its table): a motion
    other than the sweep takes none of the sweep's fields, and a waypoint or file motion,
    which starts at its own first point, not ``q0`` either."""
    defaults = dict(ROBOT_DEFAULTS[robot])
    kind = (
        motion.get("kind", "sweep")
        if isinstance(motion, dict)
        else getattr(motion, "kind", "sweep")
    )
    if kind != "sweep":
        for name in ("sweep_joint", "sweep_angle", "t_move"):
            defaults.pop(name, None)
        if kind != "cartesian":
            defaults.pop("q0", None)
    return defaults


#: Most obstacles and body spheres a scenario may hold (the QP has one row per pair).
MAX_OBSTACLES = 16
MAX_BODIES = 64


def _vector3(name: str, value: Any, unit: str = "m") -> tuple[float, float, float]:
    values = tuple(value) if isinstance(value, (list, tuple)) else None
    if values is None or len(values) != 3:
        raise ConfigError(f"{name} must have 3 components [{unit}], got {value!r}")
    for i, x in enumerate(values):
        _finite(f"{name}[{i}]", x, unit=unit)
    return (float(values[0]), float(values[1]), float(values[2]))


@dataclass(frozen=True)
class ObstacleSpec:
    """One spherical obstacle of a scenario (a ``[[scenario.obstacles]]`` table).

    Its centre is either fixed in the world (``centre``) or on the nominal end-effector path
    at ``phase · t_move`` plus ``offset``. With a ``velocity`` it moves at that constant
    velocity and passes its given point at t = 0 (``centre``) or at t = phase · t_move
    (``phase``): c(t) = c₀ + velocity · (t − t₀).

    Attributes:
        radius: Radius [m]; None for obstacle 0, whose radius is each run's r_o.
        centre: World position [m], or None when ``phase`` places it.
        phase: In [0, 1], or None when ``centre`` places it.
        offset: Added to the path point of ``phase`` [m].
        velocity: Constant velocity [m/s].
    """

    radius: float | None = None
    centre: tuple[float, float, float] | None = None
    phase: float | None = None
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.radius is not None:
            _finite("obstacle radius", self.radius, positive=True, unit="m")
            object.__setattr__(self, "radius", float(self.radius))
        if (self.centre is None) == (self.phase is None):
            raise ConfigError("an obstacle needs exactly one of centre = [x, y, z] or phase")
        if self.centre is not None:
            object.__setattr__(self, "centre", _vector3("obstacle centre", self.centre))
            if any(self.offset):
                raise ConfigError("an obstacle's offset goes with phase, not with centre")
        if self.phase is not None:
            _finite("obstacle phase", self.phase)
            if not 0.0 <= self.phase <= 1.0:
                raise ConfigError(f"obstacle phase must be in [0, 1], got {self.phase}")
            object.__setattr__(self, "phase", float(self.phase))
        object.__setattr__(self, "offset", _vector3("obstacle offset", self.offset))
        object.__setattr__(self, "velocity", _vector3("obstacle velocity", self.velocity, "m/s"))

    @property
    def moving(self) -> bool:
        """Whether the obstacle moves."""
        return any(self.velocity)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (fields left at None are left out)."""
        out: dict[str, Any] = {}
        if self.radius is not None:
            out["radius"] = self.radius
        if self.centre is not None:
            out["centre"] = list(self.centre)
        else:
            out["phase"] = self.phase
            out["offset"] = list(self.offset)
        out["velocity"] = list(self.velocity)
        return out


@dataclass(frozen=True)
class BodySpec:
    """One sphere on the robot that the filter keeps out of every obstacle.

    Attributes:
        frame: A Pinocchio frame of the robot.
        offset: The sphere's centre in the frame's coordinates [m].
        radius: Its radius [m].
    """

    frame: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.1

    def __post_init__(self) -> None:
        if not isinstance(self.frame, str) or not self.frame:
            raise ConfigError(f"a body's frame must be a non-empty string, got {self.frame!r}")
        object.__setattr__(self, "offset", _vector3(f"body offset ({self.frame})", self.offset))
        _finite(f"body radius ({self.frame})", self.radius, positive=True, unit="m")
        object.__setattr__(self, "radius", float(self.radius))

    def as_dict(self) -> dict[str, Any]:
        return {"frame": self.frame, "offset": list(self.offset), "radius": self.radius}


def _tables(source: str, name: str, value: Any, keys: tuple[str, ...]) -> list[dict[str, Any]]:
    """A list of TOML tables with only ``keys``."""
    if not isinstance(value, (list, tuple)) or not all(isinstance(t, dict) for t in value):
        raise ConfigError(f"{source}: {name} must be a list of tables ([[scenario.{name}]])")
    for i, table in enumerate(value):
        refuse_unknown_keys(table, keys, f"{source}: {name}[{i}]: unknown key(s)")
    return list(value)


def _extension_value(source: str, name: str, value: Any) -> Any:
    """``bodies``, ``obstacles`` or ``locked_joints`` from their TOML / JSON form."""
    try:
        if name == "bodies":
            if isinstance(value, str):
                return value
            tables = _tables(source, name, value, ("frame", "offset", "radius"))
            for i, table in enumerate(tables):
                if "radius" not in table:
                    frame = f" (frame {table['frame']})" if "frame" in table else ""
                    raise ConfigError(f"bodies[{i}]{frame} needs a radius [m]")
            return tuple(BodySpec(**t) for t in tables)
        if name == "obstacles":
            keys = ("radius", "centre", "phase", "offset", "velocity")
            return tuple(ObstacleSpec(**t) for t in _tables(source, name, value, keys))
        if value is None:
            return None
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"locked_joints must be a list of joint names, got {value!r}")
        return tuple(value)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"{source}: {name}: {exc}") from None
