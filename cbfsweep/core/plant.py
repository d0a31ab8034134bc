"""The simulated robot where it differs from the controller's model: ``[scenario.plant]``.

The controller and the safety filter always use the robot's URDF model. The plant, the robot
that is simulated, may carry a payload the controller does not know, have link masses off by a
factor, and lose torque to joint friction:

- ``payload_mass`` [kg] at ``payload_com`` [m] in the tool frame (the scenario's ``frame``): a
  point mass added to the inertia of the link that carries the tool frame;
- ``link_mass_scale``: every link's mass and rotational inertia times this factor (the centres
  of mass stay), before the payload is added;
- ``friction_viscous`` [N·m·s/rad] and ``friction_coulomb`` [N·m], one value for every joint or
  one per joint: the plant's joints feel τ_f = −b q̇ − c tanh(q̇ / ε), ε = 1e-3 rad/s (Coulomb
  friction smoothed over ε), so that M_p q̈ = τ − C_p q̇ − G_p + τ_f; the kernel takes τ_f at
  the step's end velocity (``kernel.run.plant_dynamics``).

All default to none: the plant is then the model, runs take the exact computed-torque path
(q̈ = a_ref − M⁻¹ τ_qp) and the scenario, its hash and its numbers are those without the table.
``Robot.plant_model`` builds the plant's Pinocchio model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..exceptions import ConfigError

Array = npt.NDArray[np.float64]

#: Largest payload accepted [kg] (a UR10 is rated for 10 kg; beyond this a typo is likelier).
MAX_PAYLOAD_KG = 1000.0


def _number(name: str, value: Any, unit: str, *, low: float = 0.0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"plant {name} must be a number [{unit}], got {value!r}")
    x = float(value)
    if not (math.isfinite(x) and x >= low):
        raise ConfigError(f"plant {name} must be finite and >= {low:g} [{unit}], got {value!r}")
    return x


def _per_joint(name: str, value: Any, unit: str) -> tuple[float, ...]:
    values = value if isinstance(value, (list, tuple)) else [value]
    if not values:
        raise ConfigError(f"plant {name} must be one number or one per joint, got []")
    return tuple(_number(name, v, unit) for v in values)


@dataclass(frozen=True)
class PlantSpec:
    """How the simulated robot differs from the controller's model (the module docstring).

    Attributes:
        payload_mass: Point mass at the tool frame [kg], ≥ 0.
        payload_com: Its position in the tool frame [m], shape (3,).
        link_mass_scale: Factor on every link's mass and rotational inertia, > 0.
        friction_viscous: b [N·m·s/rad], ≥ 0: one value, or one per joint (velocity index).
        friction_coulomb: c [N·m], ≥ 0: one value, or one per joint.
    """

    payload_mass: float = 0.0
    payload_com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    link_mass_scale: float = 1.0
    friction_viscous: tuple[float, ...] = (0.0,)
    friction_coulomb: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        mass = _number("payload_mass", self.payload_mass, "kg")
        if mass > MAX_PAYLOAD_KG:
            raise ConfigError(
                f"plant payload_mass must be at most {MAX_PAYLOAD_KG:g} kg, got {mass}"
            )
        object.__setattr__(self, "payload_mass", mass)
        com = self.payload_com
        if not isinstance(com, (list, tuple)) or len(com) != 3:
            raise ConfigError(f"plant payload_com must be [x, y, z] [m], got {com!r}")
        object.__setattr__(
            self, "payload_com", tuple(_number("payload_com", c, "m", low=-math.inf) for c in com)
        )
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

    @property
    def is_model(self) -> bool:
        """Whether the plant is the controller's model (every field at its default)."""
        return self == PlantSpec()

    @property
    def changes_inertia(self) -> bool:
        """Whether the plant's masses differ from the model's (payload or mass scale)."""
        return self.payload_mass > 0.0 or self.link_mass_scale != 1.0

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


#: The keys of a ``[scenario.plant]`` table.
PLANT_KEYS = tuple(PlantSpec.__dataclass_fields__)


def plant_from_table(table: Any) -> PlantSpec:
    """A :class:`PlantSpec` from a ``[scenario.plant]`` table (or its JSON form)."""
    if isinstance(table, PlantSpec):
        return table
    if not isinstance(table, dict):
        raise ConfigError(f"plant must be a table ([scenario.plant]), got {table!r}")
    unknown = sorted(set(table) - set(PLANT_KEYS))
    if unknown:
        raise ConfigError(
            f"plant: unknown key(s) {', '.join(unknown)}; available: {', '.join(PLANT_KEYS)}"
        )
    return PlantSpec(**table)


__all__ = ["MAX_PAYLOAD_KG", "PLANT_KEYS", "PlantSpec", "plant_from_table"]
