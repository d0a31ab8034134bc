"""The simulated robot where it differs from the controller's model: ``[scenario.plant]``.

The controller and the safety filter always use the robot's URDF model and what they measure
and perceive. The plant, the robot that is simulated, may carry a payload the controller does
not know, have link masses off by a factor, and lose torque to joint friction:

- ``payload_mass`` [kg] at ``payload_com`` [m] in the tool frame (the scenario's ``frame``): a
  point mass added to the inertia of the link that carries the tool frame;
- ``link_mass_scale``: every link's mass and rotational inertia times this factor (the centres
  of mass stay), before the payload is added;
- ``friction_viscous`` [N·m·s/rad] and ``friction_coulomb`` [N·m], one value for every joint or
  one per joint: the plant's joints feel τ_f = −b q̇ − c tanh(q̇ / ε), ε = 1e-3 rad/s (Coulomb
  friction smoothed over ε), so that M_p q̈ = τ − C_p q̇ − G_p + τ_f; the kernel takes τ_f at
  the step's end velocity (``kernel.run.plant_dynamics``).

The signals between them may be imperfect (steps k of dt, the state (q_k, v_k) the plant's):

- ``control_period_steps`` P ≥ 1: the controller and the filter are evaluated at the steps
  with k mod P = 0 only; their torque is held over the P steps (zero-order hold);
- ``delay_steps`` d ≥ 0: the controller at step k uses the measurement taken at step
  j = max(k − d, 0) (for k < d, the measurement of the initial state);
- ``q_noise`` [rad] and ``v_noise`` [rad/s]: the measurement taken at step j is
  (q_j + n_q[j], v_j + n_v[j]), n ~ N(0, σ²) per joint and step;
- ``torque_noise`` [N·m]: the plant feels τ + n_τ[k] at each step k (τ: the controller's
  command, which the trajectory and the effort metrics report);
- ``noise_seed``: the noise arrays of shape (steps, nv) are drawn before the run, each only when
  its σ > 0, from ``default_rng(SeedSequence(noise_seed).spawn(3)[s])``, s = 0, 1, 2 for
  n_τ, n_q, n_v (:meth:`PlantSpec.noise`), and passed to either engine, which therefore see
  the same numbers; with every σ = 0 the seed is normalised to 0 (it means nothing then);
- ``obstacle_centre_error`` [m] (3,) and ``obstacle_radius_error`` [m]: the filter sees every
  obstacle at its centre plus the error (at every time, for a moving one) with its radius plus
  the error (which must stay > 0); every clearance metric uses the true obstacles.

All default to none: the plant is then the model, runs take the exact computed-torque path
(q̈ = a_ref − M⁻¹ τ_qp) and the scenario, its hash and its numbers are those without the table.
``Robot.plant_model`` builds the plant's Pinocchio model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..exceptions import ConfigError, refuse_unknown_keys

Array = npt.NDArray[np.float64]

#: Largest payload accepted [kg] (a UR10 is rated for 10 kg; beyond this a typo is likelier).
MAX_PAYLOAD_KG = 1000.0
#: Largest delay and control period accepted [steps] (beyond this a typo is likelier).
MAX_SIGNAL_STEPS = 10_000
#: The order of the noise streams spawned from ``noise_seed``.
NOISE_STREAMS = ("torque_noise", "q_noise", "v_noise")
#: Fields that are integers.
INTEGER_KEYS = ("delay_steps", "control_period_steps", "noise_seed")


def _number(name: str, value: Any, unit: str, *, low: float = 0.0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"plant {name} must be a number [{unit}], got {value!r}")
    x = float(value)
    if not (math.isfinite(x) and x >= low):
        raise ConfigError(f"plant {name} must be finite and >= {low:g} [{unit}], got {value!r}")
    return x


def _integer(name: str, value: Any, low: int, high: int) -> int:
    whole = isinstance(value, float) and value.is_integer()
    if isinstance(value, bool) or not (isinstance(value, int) or whole):
        raise ConfigError(f"plant {name} must be an integer, got {value!r}")
    if not low <= int(value) <= high:
        raise ConfigError(f"plant {name} must be in {low}..{high}, got {value!r}")
    return int(value)


def _per_joint(name: str, value: Any, unit: str) -> tuple[float, ...]:
    values = value if isinstance(value, (list, tuple)) else [value]
    if not values:
        raise ConfigError(f"plant {name} must be one number or one per joint, got []")
    return tuple(_number(name, v, unit) for v in values)


def _vector3(name: str, value: Any) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(f"plant {name} must be [x, y, z] [m], got {value!r}")
    return tuple(_number(name, c, "m", low=-math.inf) for c in value)


class PlantNoise(NamedTuple):
    """The noise of one run, each (steps, nv), or (0, nv) when its σ is 0.

    Attributes:
        torque: n_τ [N·m]. q: n_q [rad]. v: n_v [rad/s].
    """

    torque: Array
    q: Array
    v: Array


@dataclass(frozen=True)
class PlantSpec:
    """How the simulated robot and its signals differ from the controller's model (the module
    docstring).

    Attributes:
        payload_mass: Point mass at the tool frame [kg], ≥ 0.
        payload_com: Its position in the tool frame [m], shape (3,).
        link_mass_scale: Factor on every link's mass and rotational inertia, > 0.
        friction_viscous: b [N·m·s/rad], ≥ 0: one value, or one per joint (velocity index).
        friction_coulomb: c [N·m], ≥ 0: one value, or one per joint.
        torque_noise: σ of the torque the plant feels beyond the command [N·m], ≥ 0.
        q_noise, v_noise: σ of the measured positions [rad] and velocities [rad/s], ≥ 0.
        delay_steps: d, the measurement's age [steps], ≥ 0.
        control_period_steps: P, steps between the controller's evaluations, ≥ 1.
        obstacle_centre_error: Perceived minus true centre of every obstacle [m], (3,).
        obstacle_radius_error: Perceived minus true radius of every obstacle [m].
        noise_seed: Seed of the noise streams, ≥ 0 (0 when every σ is 0).
    """

    payload_mass: float = 0.0
    payload_com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    link_mass_scale: float = 1.0
    friction_viscous: tuple[float, ...] = (0.0,)
    friction_coulomb: tuple[float, ...] = (0.0,)
    torque_noise: float = 0.0
    q_noise: float = 0.0
    v_noise: float = 0.0
    delay_steps: int = 0
    control_period_steps: int = 1
    obstacle_centre_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    obstacle_radius_error: float = 0.0
    noise_seed: int = 0

    def __post_init__(self) -> None:
        mass = _number("payload_mass", self.payload_mass, "kg")
        if mass > MAX_PAYLOAD_KG:
            raise ConfigError(
                f"plant payload_mass must be at most {MAX_PAYLOAD_KG:g} kg, got {mass}"
            )
        object.__setattr__(self, "payload_mass", mass)
        object.__setattr__(self, "payload_com", _vector3("payload_com", self.payload_com))
        scale = _number("link_mass_scale", self.link_mass_scale, "1")
        if scale <= 0.0:
            raise ConfigError(f"plant link_mass_scale must be > 0, got {self.link_mass_scale!r}")
        object.__setattr__(self, "link_mass_scale", scale)
        for name, unit in (("friction_viscous", "N·m·s/rad"), ("friction_coulomb", "N·m")):
            values = _per_joint(name, getattr(self, name), unit)
            if len(set(values)) == 1:  # the same for every joint: one value (one hash)
                values = values[:1]
            object.__setattr__(self, name, values)
        if mass == 0.0:  # no payload: its position means nothing (and leaves the hash alone)
            object.__setattr__(self, "payload_com", (0.0, 0.0, 0.0))
        self._check_signals()

    def _check_signals(self) -> None:
        """Validate (and normalise) the signal fields: noise, delay, period, perception."""
        for name, unit in (("torque_noise", "N·m"), ("q_noise", "rad"), ("v_noise", "rad/s")):
            object.__setattr__(self, name, _number(name, getattr(self, name), unit))
        object.__setattr__(
            self, "delay_steps", _integer("delay_steps", self.delay_steps, 0, MAX_SIGNAL_STEPS)
        )
        period = _integer("control_period_steps", self.control_period_steps, 1, MAX_SIGNAL_STEPS)
        object.__setattr__(self, "control_period_steps", period)
        error = _vector3("obstacle_centre_error", self.obstacle_centre_error)
        object.__setattr__(self, "obstacle_centre_error", error)
        radius = _number("obstacle_radius_error", self.obstacle_radius_error, "m", low=-math.inf)
        object.__setattr__(self, "obstacle_radius_error", radius)
        seed = _integer("noise_seed", self.noise_seed, 0, 2**63 - 1)
        object.__setattr__(self, "noise_seed", seed if self.noisy else 0)

    @property
    def is_model(self) -> bool:
        """Whether the plant is the controller's model (every field at its default)."""
        return self == PlantSpec()

    @property
    def changes_inertia(self) -> bool:
        """Whether the plant's masses differ from the model's (payload or mass scale)."""
        return self.payload_mass > 0.0 or self.link_mass_scale != 1.0

    @property
    def noisy(self) -> bool:
        """Whether any noise has σ > 0."""
        return any(getattr(self, name) > 0.0 for name in NOISE_STREAMS)

    @property
    def perceives(self) -> bool:
        """Whether the filter sees the obstacles other than they are."""
        return any(self.obstacle_centre_error) or self.obstacle_radius_error != 0.0

    @property
    def delays_state(self) -> bool:
        """Whether the controller may act on a state other than the plant's at that step:
        measurement noise, a delay or a control period longer than one step."""
        return (
            self.q_noise > 0.0
            or self.v_noise > 0.0
            or self.delay_steps > 0
            or self.control_period_steps > 1
        )

    @property
    def own_dynamics(self) -> bool:
        """Whether the plant's q̈ needs its own dynamics: computed torque does not cancel them
        (another inertia, friction, torque noise, or a controller acting on another state).
        False: q̈ = a_ref − M⁻¹ τ_qp exactly."""
        friction = any(self.friction_viscous) or any(self.friction_coulomb)
        return self.changes_inertia or friction or self.torque_noise > 0.0 or self.delays_state

    def as_dict(self) -> dict[str, Any]:
        """The fields that differ from their default, JSON-able (``[scenario.plant]`` keys)."""
        out: dict[str, Any] = {}
        for name, default in PlantSpec.__dataclass_fields__.items():
            value = getattr(self, name)
            if value != default.default:
                out[name] = list(value) if isinstance(value, tuple) else value
        return out

    def friction(self, nv: int) -> tuple[Array, Array]:
        """(b, c) per joint, each shape (nv,).

        Raises:
            ConfigError: A list whose length is neither 1 nor ``nv``.
        """
        out = []
        for name in ("friction_viscous", "friction_coulomb"):
            values = getattr(self, name)
            if len(values) not in (1, nv):
                raise ConfigError(
                    f"plant {name} has {len(values)} values; give one, or one per joint ({nv})"
                )
            out.append(np.broadcast_to(np.asarray(values, dtype=float), (nv,)).copy())
        return out[0], out[1]

    def noise(self, steps: int, nv: int) -> PlantNoise:
        """The run's noise (:class:`PlantNoise`): stream s of :data:`NOISE_STREAMS` is
        ``default_rng(SeedSequence(noise_seed).spawn(3)[s]).normal(0, σ_s, (steps, nv))``,
        drawn only when σ_s > 0 (else shape (0, nv))."""
        streams = np.random.SeedSequence(self.noise_seed).spawn(len(NOISE_STREAMS))
        out = []
        for name, stream in zip(NOISE_STREAMS, streams, strict=True):
            sigma = getattr(self, name)
            if sigma > 0.0:
                out.append(np.random.default_rng(stream).normal(0.0, sigma, (steps, nv)))
            else:
                out.append(np.zeros((0, nv)))
        return PlantNoise(*out)

    def perceived_radius(self, radius: float, what: str) -> float:
        """The radius the filter sees of an obstacle of true ``radius`` [m].

        Raises:
            ConfigError: It would not be > 0 (``what`` names the obstacle in the message).
        """
        seen = radius + self.obstacle_radius_error
        if not seen > 0.0:
            raise ConfigError(
                f"plant obstacle_radius_error = {self.obstacle_radius_error} m makes {what} "
                f"(radius {radius} m) seen with radius {seen:g} m; it must stay > 0"
            )
        return seen


#: The keys of a ``[scenario.plant]`` table.
PLANT_KEYS = tuple(PlantSpec.__dataclass_fields__)


def plant_from_table(table: Any) -> PlantSpec:
    """A :class:`PlantSpec` from a ``[scenario.plant]`` table (or its JSON form)."""
    if isinstance(table, PlantSpec):
        return table
    if not isinstance(table, dict):
        raise ConfigError(f"plant must be a table ([scenario.plant]), got {table!r}")
    refuse_unknown_keys(table, PLANT_KEYS, "plant: unknown key(s)")
    return PlantSpec(**table)


__all__ = [
    "INTEGER_KEYS",
    "MAX_PAYLOAD_KG",
    "MAX_SIGNAL_STEPS",
    "NOISE_STREAMS",
    "PLANT_KEYS",
    "PlantNoise",
    "PlantSpec",
    "plant_from_table",
]
