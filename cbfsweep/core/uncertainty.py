"""What is uncertain about the plant: an ``[uncertainty]`` table of ranges and distributions.

Each key is a scalar field of ``[scenario.plant]`` (:class:`~cbfsweep.core.plant.PlantSpec`)
and says where its true value may lie:

- ``[low, high]``: uniform on the interval (``low`` ≤ ``high``);
- ``{mean, std, low, high}``: a normal distribution truncated to [low, high] (``std`` > 0).

A key set so replaces the plant's value; the other fields stay at the scenario's. The box
[low, high] of every key is what the falsifier searches (:mod:`cbfsweep.search.falsify`).

Sample ``index`` of ``seed`` takes one uniform number per key from
``numpy.random.default_rng([seed, index, k])`` (k: the key's place in :data:`UNCERTAIN_KEYS`)
and maps it through the key's quantile function (:meth:`Distribution.value`): the same plant
whatever else is drawn or however the other keys' ranges change, so every gain pair meets the
same plants (common random numbers).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

from ..exceptions import ConfigError
from .config import Scenario
from .plant import PLANT_KEYS, PlantSpec, plant_from_table

#: The plant fields an ``[uncertainty]`` table may name (the scalar ones).
UNCERTAIN_KEYS = tuple(k for k in PLANT_KEYS if k != "payload_com")


@dataclass(frozen=True)
class Distribution:
    """Where one plant field's true value lies.

    Attributes:
        low, high: The interval [low, high] (the box the falsifier searches).
        mean, std: A normal truncated to the interval; None: uniform on it.
    """

    low: float
    high: float
    mean: float | None = None
    std: float | None = None

    def value(self, u: float) -> float:
        """The value at quantile ``u`` ∈ [0, 1): low + u (high − low), or the truncated
        normal's inverse CDF, Φ⁻¹(Φ(low) + u (Φ(high) − Φ(low)))."""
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
    try:  # the interval's ends must be plants
        for x in (low, high):
            plant_from_table({key: x})
    except ConfigError as exc:
        raise ConfigError(f"uncertainty {key}: [{low}, {high}]: {exc}") from None
    return Distribution(low, high, mean, std)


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

    def plant(self, base: PlantSpec, values: Mapping[str, float]) -> PlantSpec:
        """``base`` with ``values`` (one per key) in place of its fields."""
        changes: dict[str, Any] = {}
        for key, value in values.items():
            changes[key] = (float(value),) if key.startswith("friction") else float(value)
        return dataclasses.replace(base, **changes)

    def scenario(self, base: Scenario, values: Mapping[str, float]) -> Scenario:
        """``base`` whose plant has ``values``."""
        return base.replace(plant=self.plant(base.plant, values).as_dict())

    def sample(self, seed: int, index: int) -> dict[str, float]:
        """Sample ``index`` of ``seed``: one value per key (see the module docstring)."""
        out = {}
        for key, dist in self.fields:
            stream = np.random.default_rng([seed, index, UNCERTAIN_KEYS.index(key)])
            out[key] = dist.value(float(stream.random()))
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
    unknown = sorted(set(table) - set(UNCERTAIN_KEYS))
    if unknown:
        raise ConfigError(
            f"{source}: unknown uncertainty key(s) {', '.join(unknown)}; "
            f"available: {', '.join(UNCERTAIN_KEYS)}"
        )
    try:
        fields = tuple((k, distribution(k, table[k])) for k in UNCERTAIN_KEYS if k in table)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return Uncertainty(fields)


__all__ = [
    "UNCERTAIN_KEYS",
    "Distribution",
    "Uncertainty",
    "distribution",
    "uncertainty_from_table",
]
