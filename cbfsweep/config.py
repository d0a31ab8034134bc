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
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from .exceptions import ConfigError

INTEGRATORS = ("semi-implicit-euler", "rk4")

#: Most memory the arrays of one run may take [bytes]; a scenario needing more is refused.
MAX_RUN_BYTES = 2**30


def run_memory_bytes(steps: float, nq: int) -> float:
    """Memory [bytes] of the arrays :meth:`cbfsweep.simulate.Simulator.run` allocates.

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
        wrist_lock: Add the equality τ_qp[3:6] = 0 (the paper's constraint).
        torque_limits: Enforce the URDF effort limits on the applied torque inside the QP.
        dt: Control and integration step [s].
        log_dt: Period of the stored trajectory samples [s]; a multiple of ``dt``.
        integrator: ``"semi-implicit-euler"`` or ``"rk4"`` (zero-order hold on the torque).
        reach_tol: A run has reached its goal when the final end-effector error is at most
            this [m].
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
    wrist_lock: bool = True
    torque_limits: bool = False
    dt: float = 1e-3
    log_dt: float = 1e-2
    integrator: str = "semi-implicit-euler"
    reach_tol: float = 0.02

    def __post_init__(self) -> None:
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
        if self.r_pad < 0:
            raise ConfigError(f"r_pad must be non-negative, got {self.r_pad}")
        _finite("obstacle_phase", self.obstacle_phase)
        if not 0.0 <= self.obstacle_phase <= 1.0:
            raise ConfigError(f"obstacle_phase must be in [0, 1], got {self.obstacle_phase}")
        if self.t_end < self.t_move:
            raise ConfigError(f"t_end ({self.t_end} s) must be at least t_move ({self.t_move} s)")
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


def scenario_from_dict(values: dict[str, Any], *, source: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from plain values, refusing unknown keys and wrong types."""
    unknown = sorted(set(values) - set(_SCENARIO_FIELDS))
    if unknown:
        raise ConfigError(
            f"{source}: unknown scenario key(s) {', '.join(unknown)}; "
            f"available: {', '.join(_SCENARIO_FIELDS)}"
        )
    kwargs: dict[str, Any] = {}
    defaults = Scenario()
    for name, value in values.items():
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
    unknown = sorted(set(document) - {"scenario", "grid"})
    if unknown:
        raise ConfigError(
            f"{path}: unknown table(s) {', '.join(unknown)}; expected [scenario] (and [grid])"
        )
    table = document.get("scenario", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: [scenario] must be a table")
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
    payload = json.dumps(scenario.as_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


#: Version of what a run computes. Bump it with any change that alters a run's numbers (even in
#: the last digit): it is part of every run_id, so a database resumed after such a change
#: simulates the runs anew instead of mixing results of two versions of the simulator.
SIMULATION_VERSION = 2


def run_id(scenario: Scenario, spec: RunSpec, solver: str) -> str:
    """Content-derived id of a run: the same scenario, solver, parameters and
    :data:`SIMULATION_VERSION` give the same id."""
    payload = json.dumps(
        {
            "simulation_version": SIMULATION_VERSION,
            "scenario": scenario.as_dict(),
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
    "INTEGRATORS",
    "MAX_RUN_BYTES",
    "SIMULATION_VERSION",
    "RunSpec",
    "Scenario",
    "load_scenario",
    "read_toml",
    "run_id",
    "run_memory_bytes",
    "scenario_from_dict",
    "scenario_hash",
]
