"""What is uncertain about the plant: an ``[uncertainty]`` table of ranges and distributions.

Each key is a field of ``[scenario.plant]`` (:class:`~cbfsweep.core.plant.PlantSpec`; every
one but ``payload_com`` and ``noise_seed``) and says where its true value may lie:

- ``[low, high]``: uniform on the interval (``low`` ≤ ``high``); for an integer key
  (``delay_steps``, ``control_period_steps``) uniform over the integers low, …, high;
- ``{mean, std, low, high}``: a normal distribution truncated to [low, high] (``std`` > 0;
  not for an integer key).

``obstacle_centre_error`` takes one distribution that applies to each of its three axes
independently. A key set so replaces the plant's value; the other fields stay at the
scenario's. The box [low, high] of every key (of every axis) is what the falsifier searches
(:mod:`cbfsweep.search.falsify`, through :meth:`Uncertainty.parameters`).

Sample ``index`` of ``seed`` takes one uniform number per key (per axis) from
``numpy.random.default_rng([seed, index, k])`` (k: the key's stream, :data:`STREAMS`: the
scalar keys in the order of :data:`UNCERTAIN_KEYS` first, then the three axes) and maps it
through the key's quantile function (:meth:`Distribution.value`): the same plant whatever else
is drawn or however the other keys' ranges change, so every gain pair meets the same plants
(common random numbers). It also sets ``noise_seed`` from stream :data:`NOISE_SEED_STREAM`, so
each sample has noise of its own (the plant drops the seed when every noise is zero).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np

from ..exceptions import ConfigError, refuse_unknown_keys
from .config import Scenario, read_toml
from .plant import INTEGER_KEYS, PLANT_KEYS, PlantSpec, plant_from_table

#: The plant fields an ``[uncertainty]`` table may name.
UNCERTAIN_KEYS = tuple(k for k in PLANT_KEYS if k not in ("payload_com", "noise_seed"))
#: The keys whose distribution applies to each of three axes.
VECTOR_KEYS = ("obstacle_centre_error",)
#: Suffixes of a vector key's three parameters (:meth:`Uncertainty.parameters`).
AXES = ("x", "y", "z")
#: Each key's random streams: the scalar keys in order, then the axes of the vector key (fixed:
#: a key added later takes new streams, so the samples of the others do not move).
STREAMS: dict[str, tuple[int, ...]] = {
    "payload_mass": (0,),
    "link_mass_scale": (1,),
    "friction_viscous": (2,),
    "friction_coulomb": (3,),
    "torque_noise": (4,),
    "q_noise": (5,),
    "v_noise": (6,),
    "delay_steps": (7,),
    "control_period_steps": (8,),
    "obstacle_radius_error": (9,),
    "obstacle_centre_error": (10, 11, 12),
}
#: The stream of a sample's ``noise_seed``.
NOISE_SEED_STREAM = 13


@dataclass(frozen=True)
class Distribution:
    """Where one plant field's true value lies.

    Attributes:
        low, high: The interval [low, high] (the box the falsifier searches).
        mean, std: A normal truncated to the interval; None: uniform on it.
        integer: Uniform over the integers low, …, high (its values are ints).
    """

    low: float
    high: float
    mean: float | None = None
    std: float | None = None
    integer: bool = False

    def value(self, u: float) -> float:
        """The value at quantile ``u`` ∈ [0, 1): low + u (high − low), or the truncated
        normal's inverse CDF, Φ⁻¹(Φ(low) + u (Φ(high) − Φ(low))); for an integer key
        low + ⌊u (high − low + 1)⌋ (at most high)."""
        if self.integer:
            span = int(self.high) - int(self.low)
            return int(self.low) + min(math.floor(u * (span + 1)), span)
        if self.mean is None or self.std is None:
            return self.low + u * (self.high - self.low)
        normal = NormalDist(self.mean, self.std)
        lo, hi = normal.cdf(self.low), normal.cdf(self.high)
        if not hi > lo:  # the interval lies too far out in a tail: the end nearer the mass
            return self.high if self.mean > self.high else self.low
        p = lo + u * (hi - lo)
        if not 0.0 < p < 1.0:
            return self.low if p <= 0.0 else self.high
        return min(max(normal.inv_cdf(p), self.low), self.high)

    def as_dict(self) -> Any:
        if self.integer:
            return [int(self.low), int(self.high)]
        if self.mean is None:
            return [self.low, self.high]
        return {"mean": self.mean, "std": self.std, "low": self.low, "high": self.high}


def _finite(key: str, name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"uncertainty {key}: {name} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f"uncertainty {key}: {name} must be finite, got {value!r}")
    return x


def distribution(key: str, value: Any) -> Distribution:
    """The :class:`Distribution` of ``key`` from its TOML form (``[low, high]`` or a table)."""
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ConfigError(f"uncertainty {key} must be [low, high], got {value!r}")
        low, high = (_finite(key, n, v) for n, v in zip(("low", "high"), value, strict=True))
        mean = std = None
    elif isinstance(value, Mapping):
        unknown = sorted(set(value) - {"mean", "std", "low", "high"})
        missing = sorted({"mean", "std", "low", "high"} - set(value))
        if unknown or missing:
            raise ConfigError(
                f"uncertainty {key} must be {{mean, std, low, high}}; "
                + (
                    f"unknown: {', '.join(unknown)}"
                    if unknown
                    else f"missing: {', '.join(missing)}"
                )
            )
        low, high = _finite(key, "low", value["low"]), _finite(key, "high", value["high"])
        mean, std = _finite(key, "mean", value["mean"]), _finite(key, "std", value["std"])
        if not std > 0:
            raise ConfigError(f"uncertainty {key}: std must be > 0, got {std}")
    else:
        raise ConfigError(
            f"uncertainty {key} must be [low, high] or {{mean, std, low, high}}, got {value!r}"
        )
    if not low <= high:
        raise ConfigError(f"uncertainty {key}: low ({low}) must be <= high ({high})")
    integer = key in INTEGER_KEYS
    if integer and mean is not None:
        raise ConfigError(
            f"uncertainty {key} is an integer: give [low, high] (uniform over the integers)"
        )
    try:  # the interval's ends must be plants
        for x in (low, high):
            plant_from_table({key: (x, x, x) if key in VECTOR_KEYS else x})
    except ConfigError as exc:
        raise ConfigError(f"uncertainty {key}: [{low}, {high}]: {exc}") from None
    return Distribution(low, high, mean, std, integer)


@dataclass(frozen=True)
class Parameter:
    """One coordinate of the box: a scalar key, or one axis of a vector key.

    Attributes:
        name: ``key``, or ``key_x`` … ``key_z``. key: The plant field. axis: 0–2, or None.
        distribution: Its :class:`Distribution`.
    """

    name: str
    key: str
    axis: int | None
    distribution: Distribution


@dataclass(frozen=True)
class Uncertainty:
    """The ``[uncertainty]`` table: a :class:`Distribution` per plant field.

    Attributes:
        fields: (key, distribution) pairs, in the order of :data:`UNCERTAIN_KEYS`.
    """

    fields: tuple[tuple[str, Distribution], ...]

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(key for key, _ in self.fields)

    @property
    def parameters(self) -> tuple[Parameter, ...]:
        """The box's coordinates: each scalar key, and each axis of a vector key."""
        out = []
        for key, dist in self.fields:
            if key in VECTOR_KEYS:
                out += [Parameter(f"{key}_{c}", key, a, dist) for a, c in enumerate(AXES)]
            else:
                out.append(Parameter(key, key, None, dist))
        return tuple(out)

    def values(self, coordinates: Mapping[str, float]) -> dict[str, Any]:
        """The plant values (one per key, a vector key's as (x, y, z)) of a point of the box
        given by its coordinates (one per :attr:`parameters` name)."""
        out: dict[str, Any] = {}
        for p in self.parameters:
            x = coordinates[p.name]
            value: float = round(x) if p.distribution.integer else float(x)
            if p.axis is None:
                out[p.key] = value
            else:
                out[p.key] = (*out.get(p.key, ()), value)
        return out

    def plant(self, base: PlantSpec, values: Mapping[str, Any]) -> PlantSpec:
        """``base`` with ``values`` (one per key; ``noise_seed`` too) in place of its fields."""
        changes: dict[str, Any] = {}
        for key, value in values.items():
            if key.startswith("friction"):
                changes[key] = (float(value),)
            elif key in VECTOR_KEYS:
                changes[key] = tuple(float(x) for x in value)
            elif key in INTEGER_KEYS:
                changes[key] = int(value)
            else:
                changes[key] = float(value)
        return dataclasses.replace(base, **changes)

    def scenario(self, base: Scenario, values: Mapping[str, Any]) -> Scenario:
        """``base`` whose plant has ``values``."""
        return base.replace(plant=self.plant(base.plant, values).as_dict())

    def sample(self, seed: int, index: int) -> dict[str, Any]:
        """Sample ``index`` of ``seed``: one value per key (a vector key's (x, y, z)) and its
        ``noise_seed`` (see the module docstring)."""

        def uniform(stream: int) -> float:
            return float(np.random.default_rng([seed, index, stream]).random())

        out: dict[str, Any] = {}
        for key, dist in self.fields:
            values = tuple(dist.value(uniform(k)) for k in STREAMS[key])
            out[key] = values if key in VECTOR_KEYS else values[0]
        noise = np.random.default_rng([seed, index, NOISE_SEED_STREAM])
        out["noise_seed"] = int(noise.integers(0, 2**63 - 1))
        return out

    def as_dict(self) -> dict[str, Any]:
        return {key: dist.as_dict() for key, dist in self.fields}


def uncertainty_from_table(table: Any, *, source: str = "uncertainty") -> Uncertainty:
    """An :class:`Uncertainty` from an ``[uncertainty]`` table.

    Raises:
        ConfigError: Not a table, empty, a key that is no scalar plant field, or a bad range.
    """
    if not isinstance(table, Mapping) or not table:
        raise ConfigError(f"{source}: [uncertainty] must be a table with at least one key")
    refuse_unknown_keys(table, UNCERTAIN_KEYS, f"{source}: unknown uncertainty key(s)")
    try:
        fields = tuple((k, distribution(k, table[k])) for k in UNCERTAIN_KEYS if k in table)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return Uncertainty(fields)


def uncertainty_of_file(
    file: str | Path | None,
    default: str | Path | None,
    *,
    needed_by: str,
    missing: str = "no scenario file",
) -> Uncertainty:
    """The ``[uncertainty]`` table of ``file``, else of ``default`` (the file the command
    read its scenario or grid from).

    Args:
        file: The file given for the table, or None. default: The file to read it from
            otherwise, or None. needed_by: The field that asked for samples (its name goes
            into the message). missing: What the message says when both are None.

    Raises:
        ConfigError: Neither file holds the table (field ``uncertainty``), or it is invalid.
    """
    source = file if file is not None else default
    table = None if source is None else read_toml(source).get("uncertainty")
    if table is None:
        where = missing if source is None else f"{source} has none"
        raise ConfigError(
            "{" + needed_by + "} needs an [uncertainty] table: " + where + "; give one with "
            "{uncertainty} FILE (docs/uncertainty/ur10.toml is an example)",
            field="uncertainty",
            inputs=(needed_by, "uncertainty"),
        )
    return uncertainty_from_table(table, source=str(source))


__all__ = [
    "AXES",
    "NOISE_SEED_STREAM",
    "STREAMS",
    "UNCERTAIN_KEYS",
    "VECTOR_KEYS",
    "Distribution",
    "Parameter",
    "Uncertainty",
    "distribution",
    "uncertainty_from_table",
    "uncertainty_of_file",
]
