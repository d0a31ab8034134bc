"""The scenario: :class:`Scenario`, its validation when built, and :func:`scenario_from_dict`.

Every number of the default scenario (``docs/scenario.md``) is a field of :class:`Scenario`;
a TOML file's ``[scenario]`` table overrides any of them (read by
:mod:`cbfsweep.core.toml_reader`). Every name is importable from :mod:`cbfsweep.core.config`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

from ..exceptions import ConfigError, refuse_unknown_keys
from .motion_spec import MotionSpec, motion_from_table
from .plant import PlantSpec, plant_from_table
from .scenario_parts import (
    BODY_MODES,
    IDENTITY,
    INTEGRATORS,
    MAX_BODIES,
    MAX_OBSTACLES,
    MAX_RUN_BYTES,
    PANDA_FINGERS,
    QP_METRICS,
    ROBOT_DEFAULTS,
    ROBOTS,
    BodySpec,
    ObstacleSpec,
    _extension_value,
    _finite,
    _robot_defaults,
    run_memory_bytes,
)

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
