"""Frozen, validated configuration: the scenario, one run's parameters, and the only TOML reader.

Every number of the default scenario (``docs/scenario.md``) is a field of :class:`Scenario`;
a TOML file's ``[scenario]`` table overrides any of them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from ..exceptions import ConfigError, refuse_unknown_keys
from .motion_spec import MotionSpec, motion_from_table
from .plant import PlantSpec, plant_from_table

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


#: Fields added after the paper's scenario: left out of :meth:`Scenario.as_dict` while they
#: hold their default (and the robot's :data:`ROBOT_DEFAULTS` has no other value for them), so
#: the hash (and every run id) of an older scenario does not change.
_EXTENSION_DEFAULTS: dict[str, Any] = {
    "robot": "",
    "bodies": "ee",
    "obstacles": (),
    "locked_joints": None,
    "plant": PlantSpec(),
    "ki": 0.0,
    "motion": MotionSpec(),
    "qp_metric": IDENTITY,
}


@dataclass(frozen=True)
class Scenario:
    """Everything about one experiment except the obstacle radius and the two ECBF gains.

    Attributes:
        urdf: Path of a URDF file; empty means the UR10 of ``example-robot-data``.
        frame: Name of the end-effector frame whose origin is kept out of the obstacle.
        gravity: Gravity vector in the world frame [m/s²].
        q0: Start configuration [rad], shape (nq,).
        sweep_joint: Index of the joint that sweeps the semicircle.
        sweep_angle: Total rotation of ``sweep_joint`` over the move [rad].
        t_move: Duration of the quintic move [s].
        t_end: Length of a run [s]; the reference holds its end point after ``t_move``.
        obstacle_phase: Obstacle centre = end-effector position of the nominal path at
            ``obstacle_phase * t_move``.
        obstacle_offset: Added to that centre [m], shape (3,); e.g. (0, 0, 5) moves the
            obstacle out of the way.
        r_ee: Radius of the sphere around the end-effector point [m].
        r_pad: Extra safety padding of the barrier [m].
        kp: Proportional gain of computed torque [1/s²].
        kd: Derivative gain of computed torque [1/s].
        ki: Integral gain of computed torque [1/s³], ≥ 0: a_ref gains ki ∫(q_d − q̂) dt
            (q̂ the measured state; no anti-windup); 0 (the paper): no integral term.
        wrist_lock: Add the equality τ_qp[3:6] = 0 (the paper's constraint).
        torque_limits: Enforce the URDF effort limits on the applied torque inside the QP.
        dt: Control and integration step [s].
        log_dt: Period of the stored trajectory samples [s]; a multiple of ``dt``.
        integrator: ``"semi-implicit-euler"`` or ``"rk4"`` (zero-order hold on the torque).
        reach_tol: A run has reached its goal when the final end-effector error is at most
            this [m].
        robot: ``"ur10"``, ``"ur5"`` or ``"panda"`` of example-robot-data (instead of
            ``urdf``); empty: ``urdf``, or the UR10. :func:`scenario_from_dict` (a scenario
            file) fills the fields it is not given from :data:`ROBOT_DEFAULTS`.
        bodies: The spheres on the robot that the filter protects: ``"ee"`` (the paper's
            one sphere of radius ``r_ee`` at ``frame``), ``"arm"`` (the robot's builtin
            whole-arm model, :mod:`cbfsweep.core.bodies`) or a tuple of :class:`BodySpec`.
        obstacles: The obstacles (:class:`ObstacleSpec`); obstacle 0 is the swept one (its
            radius is r_o). Empty: one obstacle at ``obstacle_phase`` / ``obstacle_offset``.
        locked_joints: Names of the joints held at τ_qp = 0; None: the three wrists of a UR
            arm when ``wrist_lock`` (the paper's constraint), nothing on other arms. On the
            Panda (``robot = "panda"``) None becomes :data:`PANDA_FINGERS`.
        plant: How the simulated robot differs from the controller's model
            (:class:`~cbfsweep.core.plant.PlantSpec`, ``[scenario.plant]``); default: it is
            the model.
        motion: The desired motion (:class:`~cbfsweep.core.motion_spec.MotionSpec`,
            ``[scenario.motion]``); default: the sweep of ``sweep_joint``, ``sweep_angle``
            and ``t_move``. Another kind starts at its first point (waypoints, file: instead
            of ``q0``; cartesian: ``q0`` seeds the IK) and leaves the sweep's fields unused.
        qp_metric: What the filter minimises: ``"identity"``, |τ_qp|² (the paper's), or
            ``"inertia"``, τ_qpᵀ M⁻¹ τ_qp (the change in acceleration M⁻¹ τ_qp in the
            kinetic-energy norm; :mod:`cbfsweep.core.cbf`).
    """

    urdf: str = ""
    frame: str = "tool0"
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    q0: tuple[float, ...] = (0.0, -0.3, 0.3, 0.0, math.pi / 2, 0.0)
    sweep_joint: int = 0
    sweep_angle: float = math.pi
    t_move: float = 10.0
    t_end: float = 12.0
    obstacle_phase: float = 0.5
    obstacle_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    r_ee: float = 0.10
    r_pad: float = 0.05
    kp: float = 100.0
    kd: float = 20.0
    ki: float = 0.0
    wrist_lock: bool = True
    torque_limits: bool = False
    dt: float = 1e-3
    log_dt: float = 1e-2
    integrator: str = "semi-implicit-euler"
    reach_tol: float = 0.02
    robot: str = ""
    bodies: str | tuple[BodySpec, ...] = "ee"
    obstacles: tuple[ObstacleSpec, ...] = ()
    locked_joints: tuple[str, ...] | None = None
    plant: PlantSpec = field(default_factory=PlantSpec)
    motion: MotionSpec = field(default_factory=MotionSpec)
    qp_metric: str = IDENTITY

    def __post_init__(self) -> None:
        self._check_extensions()
        if not isinstance(self.frame, str) or not self.frame:
            raise ConfigError(f"frame must be a non-empty string, got {self.frame!r}")
        if len(self.gravity) != 3:
            raise ConfigError(f"gravity must have 3 components, got {len(self.gravity)}")
        for i, g in enumerate(self.gravity):
            _finite(f"gravity[{i}]", g, unit="m/s²")
        if len(self.obstacle_offset) != 3:
            raise ConfigError(
                f"obstacle_offset must have 3 components, got {len(self.obstacle_offset)}"
            )
        for i, x in enumerate(self.obstacle_offset):
            _finite(f"obstacle_offset[{i}]", x, unit="m")
        if len(self.q0) == 0:
            raise ConfigError("q0 must not be empty")
        for i, qi in enumerate(self.q0):
            _finite(f"q0[{i}]", qi, unit="rad")
        if not (0 <= self.sweep_joint < len(self.q0)):
            raise ConfigError(
                f"sweep_joint must index q0 (0..{len(self.q0) - 1}), got {self.sweep_joint}"
            )
        _finite("sweep_angle", self.sweep_angle, unit="rad")
        for name in ("t_move", "t_end", "r_ee", "kp", "kd", "dt", "log_dt", "reach_tol"):
            _finite(name, getattr(self, name), positive=True)
        _finite("r_pad", self.r_pad)
        _finite("ki", self.ki, unit="1/s³")
        if self.ki < 0:
            raise ConfigError(f"ki must be non-negative [1/s³], got {self.ki}")
        object.__setattr__(self, "ki", float(self.ki))
        if self.r_pad < 0:
            raise ConfigError(f"r_pad must be non-negative, got {self.r_pad}")
        _finite("obstacle_phase", self.obstacle_phase)
        if not 0.0 <= self.obstacle_phase <= 1.0:
            raise ConfigError(f"obstacle_phase must be in [0, 1], got {self.obstacle_phase}")
        self._check_motion()
        self._check_size()
        if self.integrator not in INTEGRATORS:
            raise ConfigError(
                f"integrator must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}"
            )
        ratio = self.log_dt / self.dt
        if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(f"log_dt ({self.log_dt}) must be a multiple of dt ({self.dt})")
        if self.dt > 0.02:
            raise ConfigError(f"dt must be at most 0.02 s for a stable simulation, got {self.dt}")

    def _check_extensions(self) -> None:
        """Validate robot, bodies, obstacles and locked joints."""
        if self.robot not in ("", *ROBOTS):
            raise ConfigError(f"robot must be one of {', '.join(ROBOTS)}, got {self.robot!r}")
        if self.robot and self.urdf:
            raise ConfigError("give the robot as robot = ... or as urdf = ..., not both")
        if isinstance(self.bodies, str):
            if self.bodies not in BODY_MODES:
                raise ConfigError(
                    f"bodies must be one of {', '.join(BODY_MODES)} or a list of "
                    f"{{frame, offset, radius}} tables, got {self.bodies!r}"
                )
        else:
            bodies = tuple(self.bodies)
            if not bodies or len(bodies) > MAX_BODIES:
                raise ConfigError(f"bodies must hold 1 to {MAX_BODIES} spheres, got {len(bodies)}")
            if not all(isinstance(b, BodySpec) for b in bodies):
                raise ConfigError("bodies must be BodySpec tables {frame, offset, radius}")
            object.__setattr__(self, "bodies", bodies)
        obstacles = tuple(self.obstacles)
        if len(obstacles) > MAX_OBSTACLES:
            raise ConfigError(f"at most {MAX_OBSTACLES} obstacles, got {len(obstacles)}")
        if not all(isinstance(o, ObstacleSpec) for o in obstacles):
            raise ConfigError("obstacles must be ObstacleSpec tables")
        if obstacles:
            if obstacles[0].radius is not None:
                raise ConfigError(
                    "obstacle 0 is the swept one: its radius is each run's r_o; leave out its "
                    "radius"
                )
            missing = [i for i, o in enumerate(obstacles[1:], 1) if o.radius is None]
            if missing:
                raise ConfigError(f"obstacle {missing[0]} needs a radius [m]")
            if self.obstacle_phase != 0.5 or any(self.obstacle_offset):
                raise ConfigError(
                    "obstacle_phase / obstacle_offset place obstacle 0 when there is no "
                    "[[scenario.obstacles]] list; with one, give obstacle 0 there"
                )
        object.__setattr__(self, "obstacles", obstacles)
        object.__setattr__(self, "plant", plant_from_table(self.plant))
        if self.qp_metric not in QP_METRICS:
            raise ConfigError(
                f"qp_metric must be one of {', '.join(QP_METRICS)}, got {self.qp_metric!r}"
            )
        if self.locked_joints is None and self.robot == "panda":
            object.__setattr__(self, "locked_joints", PANDA_FINGERS)
        if self.locked_joints is not None:
            names = tuple(self.locked_joints)
            if not all(isinstance(n, str) and n for n in names):
                raise ConfigError(f"locked_joints must be joint names, got {names!r}")
            if len(set(names)) != len(names):
                raise ConfigError(f"locked_joints names a joint twice: {names!r}")
            object.__setattr__(self, "locked_joints", names)

    def _check_motion(self) -> None:
        """The run lasts the motion (t_end ≥ its end); another kind than the sweep leaves the
        sweep's fields and, for waypoints, q0 (its first point replaces it) alone."""
        motion = motion_from_table(self.motion)
        object.__setattr__(self, "motion", motion)
        if motion.kind == "sweep":
            if self.t_end < self.t_move:
                raise ConfigError(
                    f"t_end ({self.t_end} s) must be at least t_move ({self.t_move} s)"
                )
            return
        default = Scenario.__dataclass_fields__
        for name in ("sweep_joint", "sweep_angle", "t_move"):
            if getattr(self, name) != default[name].default:
                raise ConfigError(
                    f"{name} belongs to the sweep motion; with [scenario.motion] kind = "
                    f"{motion.kind!r} leave it out"
                )
        end = motion.end_time
        if end is not None and self.t_end < end:
            raise ConfigError(f"t_end ({self.t_end} s) must be at least the motion's end ({end} s)")
        if motion.kind == "waypoints" and self.q0 not in (default["q0"].default, motion.q[0]):
            raise ConfigError(
                "q0 differs from the first waypoint, which is where the motion starts: leave q0 out"
            )

    def obstacle_specs(self) -> tuple[ObstacleSpec, ...]:
        """Every obstacle, obstacle 0 first (from ``obstacle_phase`` / ``obstacle_offset``
        when the scenario has no ``obstacles`` list)."""
        if self.obstacles:
            return self.obstacles
        return (ObstacleSpec(phase=self.obstacle_phase, offset=self.obstacle_offset),)

    def _check_size(self) -> None:
        """Refuse a run of no control step, or one whose arrays exceed :data:`MAX_RUN_BYTES`."""
        steps = self.t_end / self.dt  # inf when it overflows: refused below
        if math.isfinite(steps) and round(steps) < 1:
            raise ConfigError(
                f"t_end / dt = {self.t_end:g} s / {self.dt:g} s gives {round(steps)} control "
                "steps; a run needs at least 1"
            )
        needed = run_memory_bytes(steps, len(self.q0))
        if not needed <= MAX_RUN_BYTES:
            most = int(MAX_RUN_BYTES // run_memory_bytes(0, len(self.q0))) - 1
            raise ConfigError(
                f"t_end / dt = {self.t_end:g} s / {self.dt:g} s gives {steps:.3g} control steps, "
                f"about {needed / 2**30:.3g} GiB of arrays per run; the limit is "
                f"{MAX_RUN_BYTES / 2**30:g} GiB (config.MAX_RUN_BYTES), {most} steps with "
                f"{len(self.q0)} joints: shorten t_end or raise dt"
            )

    @property
    def steps(self) -> int:
        """Number of control steps of a run."""
        return round(self.t_end / self.dt)

    @property
    def log_every(self) -> int:
        """Control steps between two stored trajectory samples."""
        return round(self.log_dt / self.dt)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of every field."""
        out = dataclasses.asdict(self)
        out["gravity"] = list(self.gravity)
        out["q0"] = list(self.q0)
        out["obstacle_offset"] = list(self.obstacle_offset)
        robot_defaults = ROBOT_DEFAULTS.get(self.robot, {})
        for name, default in _EXTENSION_DEFAULTS.items():
            value = getattr(self, name)
            if value == default and robot_defaults.get(name, default) == default:
                del out[name]
            elif name == "bodies" and not isinstance(value, str):
                out[name] = [b.as_dict() for b in value]
            elif name == "obstacles":
                out[name] = [o.as_dict() for o in value]
            elif name == "locked_joints":
                out[name] = list(value)
            elif name in ("plant", "motion"):
                out[name] = value.as_dict()
        return out

    def identity(self) -> dict[str, Any]:
        """:meth:`as_dict` as the hash and the run ids see it: a motion file by its content
        (its SHA-256), not by where it lies."""
        out = self.as_dict()
        if "motion" in out:
            out["motion"] = self.motion.identity()
        return out

    def field_values(self) -> dict[str, Any]:
        """Every field in JSON form, also those :meth:`as_dict` leaves out at their default (a
        motion file by its content, as in :meth:`identity`)."""
        out = self.identity()
        for name, default in _EXTENSION_DEFAULTS.items():
            if name in ("plant", "motion") and name not in out:
                out[name] = {"kind": "sweep"} if name == "motion" else {}
            elif name not in out:
                out[name] = list(default) if isinstance(default, tuple) else default
        return out

    def replace(self, **changes: Any) -> Scenario:
        """A copy with ``changes`` applied and validated."""
        return scenario_from_dict({**self.as_dict(), **changes})


_SCENARIO_FIELDS = {f.name: f for f in fields(Scenario)}


def _as_float(source: str, name: str, value: float) -> float:
    """``float(value)``, refusing an integer too large for a float (TOML allows any)."""
    try:
        return float(value)
    except OverflowError:
        raise ConfigError(f"{source}: {name}: {value} is too large for a number") from None


def scenario_from_dict(
    values: dict[str, Any], *, source: str = "scenario", robot_defaults: bool = True
) -> Scenario:
    """Build a :class:`Scenario` from plain values, refusing unknown keys and wrong types.

    With ``robot`` one of :data:`ROBOT_DEFAULTS` (and ``robot_defaults``), every field
    ``values`` leaves out takes that robot's default (``robot = "panda"`` alone is the
    Panda's default scenario). :meth:`Scenario.as_dict` writes every field where a robot's
    default differs from the class default, so its output reads back the same either way;
    ``robot_defaults=False`` reads a stored scenario of a version without robot defaults as
    it was written.
    """
    robot = values.get("robot")
    if robot_defaults and isinstance(robot, str) and robot in ROBOT_DEFAULTS:
        values = {**_robot_defaults(robot, values.get("motion")), **values}
    refuse_unknown_keys(values, tuple(_SCENARIO_FIELDS), f"{source}: unknown scenario key(s)")
    kwargs: dict[str, Any] = {}
    defaults = Scenario()
    for name, value in values.items():
        if name in ("bodies", "obstacles", "locked_joints"):
            kwargs[name] = _extension_value(source, name, value)
            continue
        if name in ("plant", "motion"):
            try:
                read = plant_from_table if name == "plant" else motion_from_table
                kwargs[name] = read(value)
            except (ConfigError, TypeError) as exc:
                raise ConfigError(f"{source}: {exc}") from None
            continue
        default = getattr(defaults, name)
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"{source}: {name} must be true or false, got {value!r}")
        elif isinstance(default, tuple):
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{source}: {name} must be a list of numbers, got {value!r}")
            for item in value:
                if isinstance(item, bool) or not isinstance(item, (int, float)):
                    raise ConfigError(f"{source}: {name} must hold numbers, got {item!r}")
            value = tuple(_as_float(source, name, v) for v in value)
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{source}: {name} must be an integer, got {value!r}")
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{source}: {name} must be a number, got {value!r}")
            value = _as_float(source, name, value)
        elif isinstance(default, str) and not isinstance(value, str):
            raise ConfigError(f"{source}: {name} must be a string, got {value!r}")
        kwargs[name] = value
    try:
        return Scenario(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


#: Largest TOML file read [bytes]: scenarios and grids are a few hundred bytes.
MAX_TOML_BYTES = 1 << 20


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


def read_toml(path: Path | str) -> dict[str, Any]:
    """Read a TOML file, turning every failure into a one-line :class:`ConfigError`.

    Only a regular file of at most :data:`MAX_TOML_BYTES` is read (``/dev/zero`` or a FIFO
    would never end).
    """
    path = Path(path)
    try:
        if path.exists() and not path.is_file():
            raise ConfigError(f"{path}: not a regular file")
        size = path.stat().st_size
        if size > MAX_TOML_BYTES:
            raise ConfigError(
                f"{path}: {size} bytes; a TOML file may have {MAX_TOML_BYTES} (MAX_TOML_BYTES)"
            )
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None
    except RecursionError:  # tomllib recurses into nested arrays and inline tables
        raise ConfigError(f"{path}: malformed TOML: nested too deeply") from None


def load_scenario(path: Path | str | None) -> Scenario:
    """The default scenario, overridden by the ``[scenario]`` table of a TOML file if given."""
    if path is None:
        return Scenario()
    document = read_toml(path)
    unknown = sorted(set(document) - {"scenario", "grid", "uncertainty"})
    if unknown:
        raise ConfigError(
            f"{path}: unknown table(s) {', '.join(unknown)}; expected [scenario] "
            "(and [grid], [uncertainty])"
        )
    table = document.get("scenario", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: [scenario] must be a table")
    if isinstance(table.get("motion"), dict):  # a motion file is relative to the TOML
        try:
            motion = motion_from_table(table["motion"], base=Path(path).parent)
        except (ConfigError, TypeError) as exc:
            raise ConfigError(f"{path}: {exc}") from None
        table = {**table, "motion": motion}
    return scenario_from_dict(table, source=str(path))


@dataclass(frozen=True)
class RunSpec:
    """The three swept parameters of one run.

    Attributes:
        r_o: Obstacle radius [m], positive.
        k1: ECBF gain on h [1/s²], positive.
        k2: ECBF gain on ḣ [1/s], positive.
    """

    r_o: float
    k1: float
    k2: float

    def __post_init__(self) -> None:
        _finite("r_o", self.r_o, positive=True, unit="m")
        _finite("k1", self.k1, positive=True)
        _finite("k2", self.k2, positive=True)
        object.__setattr__(self, "r_o", float(self.r_o))
        object.__setattr__(self, "k1", float(self.k1))
        object.__setattr__(self, "k2", float(self.k2))

    @property
    def real_poles(self) -> bool:
        """True when s² + k2·s + k1 has real roots (k2² ≥ 4·k1)."""
        return self.k2 * self.k2 >= 4.0 * self.k1


def scenario_hash(scenario: Scenario) -> str:
    """Stable short hash of a scenario's content."""
    payload = json.dumps(scenario.identity(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


#: Version of what a run computes. Bump it with any change that alters a run's numbers (even in
#: the last digit): it is part of every run_id, so a database resumed after such a change
#: simulates the runs anew instead of mixing results of two versions of the simulator.
#: 3: the loop calls the barrier and filter objects (several bodies and obstacles); the paper
#: scenario's metrics moved by at most 1.2e-14 relative (rounding of A = S J M⁻¹), every
#: outcome of the 1764-run paper sweep is unchanged (docs/performance.md).
#: 4: the lockstep loop (core/lockstep.py): the plant's q̈ is a_ref − M⁻¹ τ_qp (computed torque
#: cancels the dynamics exactly) and τ, G come from RNEA after the loop; trajectories move at
#: the rounding level (docs/performance.md gives the full-sweep comparison).
#: 5: the filter's rows A = 2 dᵀ J M⁻¹, the closed form and M⁻¹ τ_qp run across the woken runs
#: of a step with sums in a fixed order instead of BLAS dot products (rounding level).
#: 6: min_clearance_mesh is the minimum over every step, not over the logged samples (up to
#: 1.7 mm lower at r_o = 0.6 m); a run whose joints pass 500 times their velocity limits is
#: ``diverged`` even if its state stayed finite (core/metrics.py, ``diverged``).
#: 7: the compiled kernel (core/kernel) simulates every run it covers: its own CRBA, RNEA,
#: Cholesky and sums in a fixed order instead of Pinocchio's and numpy's (rounding level;
#: docs/performance.md gives the full-sweep comparison).
SIMULATION_VERSION = 7


def run_id(scenario: Scenario, spec: RunSpec, solver: str) -> str:
    """Content-derived id of a run: the same scenario, solver, parameters and
    :data:`SIMULATION_VERSION` give the same id."""
    payload = json.dumps(
        {
            "simulation_version": SIMULATION_VERSION,
            "scenario": scenario.identity(),
            "solver": solver,
            "r_o": repr(spec.r_o),
            "k1": repr(spec.k1),
            "k2": repr(spec.k2),
        },
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:24]


__all__ = [
    "BODY_MODES",
    "IDENTITY",
    "INERTIA",
    "INTEGRATORS",
    "MAX_BODIES",
    "MAX_OBSTACLES",
    "MAX_RUN_BYTES",
    "PANDA_FINGERS",
    "QP_METRICS",
    "ROBOTS",
    "ROBOT_DEFAULTS",
    "SIMULATION_VERSION",
    "BodySpec",
    "ObstacleSpec",
    "RunSpec",
    "Scenario",
    "load_scenario",
    "read_toml",
    "run_id",
    "run_memory_bytes",
    "scenario_from_dict",
    "scenario_hash",
]
