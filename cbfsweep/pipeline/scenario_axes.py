"""Scenario axes of a grid: scenario fields swept as well as r_o × gains (``[grid.scenario]``).

An axis sets one scenario field to each of its values: a scalar field of :class:`Scenario`
(``obstacle_phase``, ``t_move``, ...), a vector field (``obstacle_offset``, ``gravity``), or a
field of one obstacle of the scenario's obstacle list (``phase``, ``radius``, ``offset``,
``velocity``, ``centre``), or a field of the plant (``[grid.scenario.plant]``:
``payload_mass``, ``delay_steps``, ``obstacle_centre_error``, ...). Axes are crossed, except
groups named in ``zip`` that move together.
Each point is validated as a :class:`Scenario`; its *features* are the swept values by column
name. :mod:`cbfsweep.pipeline.grids` re-exports what a caller needs; see ``docs/grids.md``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.config import Scenario
from ..core.plant import PLANT_KEYS
from ..exceptions import ConfigError, refuse_unknown_keys
from .axis_values import MAX_AXIS_VALUES, axis_values

#: Scalar fields of :class:`Scenario` an axis may sweep (every float field).
SCALAR_FIELDS: tuple[str, ...] = (
    "sweep_angle",
    "t_move",
    "t_end",
    "obstacle_phase",
    "r_ee",
    "r_pad",
    "kp",
    "kd",
    "ki",
    "dt",
    "log_dt",
    "reach_tol",
)
#: Fields of the scenario's motion (``[scenario.motion]``) an axis may sweep, as
#: ``motion_<field>``: the motion's time scale (waypoints, cartesian, file).
MOTION_FIELDS: tuple[str, ...] = ("motion_time_scale",)
#: Vector fields (3 components) of :class:`Scenario` an axis may sweep.
VECTOR_FIELDS: tuple[str, ...] = ("obstacle_offset", "gravity")
#: Fields of one obstacle (``[[grid.scenario.obstacles]]``) an axis may sweep.
OBSTACLE_SCALARS: tuple[str, ...] = ("phase", "radius")
OBSTACLE_VECTORS: tuple[str, ...] = ("offset", "velocity", "centre")
#: Fields of the plant (``[grid.scenario.plant]``) an axis may sweep: every one (a friction
#: axis sets one value for every joint).
PLANT_VECTORS: tuple[str, ...] = ("payload_com", "obstacle_centre_error")
PLANT_SCALARS: tuple[str, ...] = tuple(k for k in PLANT_KEYS if k not in PLANT_VECTORS)
#: Suffixes of a vector field's three feature columns.
COMPONENTS: tuple[str, ...] = ("x", "y", "z")

Vector = tuple[float, float, float]


@dataclass(frozen=True)
class ScenarioAxis:
    """One swept scenario field.

    Attributes:
        field: A field of :class:`Scenario` (``obstacle`` None) or of the obstacle's
            :class:`~cbfsweep.core.config.ObstacleSpec`.
        values: The values in order: numbers, or (x, y, z) for a vector field.
        obstacle: Index of the obstacle in ``Scenario.obstacle_specs()`` (0 is the swept
            one), or None for a field of the scenario itself.
        plant: A field of the scenario's plant (``[scenario.plant]``).
    """

    field: str
    values: tuple[Any, ...]
    obstacle: int | None = None
    plant: bool = False

    @property
    def key(self) -> str:
        """Name of the axis in ``zip`` groups: ``t_move``, ``obstacles[1].velocity``,
        ``plant.payload_mass``."""
        if self.plant:
            return f"plant.{self.field}"
        return self.field if self.obstacle is None else f"obstacles[{self.obstacle}].{self.field}"

    @property
    def vector(self) -> bool:
        """Whether the values are (x, y, z) vectors."""
        if self.plant:
            return self.field in PLANT_VECTORS
        return self.field in (VECTOR_FIELDS if self.obstacle is None else OBSTACLE_VECTORS)

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Its feature columns: ``t_move``; ``obstacle_offset_x`` ... ``_z``;
        ``obstacle1_phase``; ``obstacle1_velocity_x`` ... ``_z``."""
        stem = self.field if self.obstacle is None else f"obstacle{self.obstacle}_{self.field}"
        if self.vector:
            return tuple(f"{stem}_{c}" for c in COMPONENTS)
        return (stem,)

    def features(self, value: Any) -> dict[str, float]:
        """The feature columns of one of its values."""
        numbers = value if self.vector else (value,)
        return dict(zip(self.feature_names, (float(x) for x in numbers), strict=True))

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (part of the grid's ``grid_json``)."""
        out: dict[str, Any] = {
            "field": self.field,
            "values": [list(v) if self.vector else v for v in self.values],
        }
        if self.obstacle is not None:
            out["obstacle"] = self.obstacle
        if self.plant:
            out["plant"] = True
        return out


@dataclass(frozen=True)
class ScenarioPoint:
    """One scenario of a grid's family and its feature values.

    Attributes:
        scenario: The validated scenario of the point.
        features: Feature column name → value, the swept axes only (r_o is the run's own
            column, not a feature); ``{}`` for a grid without scenario axes.
    """

    scenario: Scenario
    features: dict[str, float]


def _number(label: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise ConfigError(f"{label}: values must be numbers, got {value!r}")
    try:
        out = float(value)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise ConfigError(f"{label}: values must be finite, got {value!r}")
    return out


def _vector(label: str, value: Any) -> Vector:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(f"{label}: each value must be a vector [x, y, z], got {value!r}")
    x, y, z = (_number(label, v) for v in value)
    return (x, y, z)


def _vector_values(label: str, value: Any, max_values: int) -> list[Vector]:
    """A list of [x, y, z], or ``{linspace = [[x, y, z], [x, y, z], n]}`` (or logspace)."""
    if isinstance(value, list):
        return [_vector(label, v) for v in value]
    ranges = ("linspace", "logspace")
    if not (isinstance(value, dict) and len(value) == 1 and next(iter(value)) in ranges):
        raise ConfigError(
            f"{label} must be a list of [x, y, z] or {{linspace = [[x, y, z], [x, y, z], n]}}, "
            f"got {value!r}"
        )
    kind, args = next(iter(value.items()))
    if (
        not isinstance(args, list)
        or len(args) != 3
        or isinstance(args[2], bool)
        or not isinstance(args[2], int)
        or not 1 <= args[2] <= max_values
    ):
        raise ConfigError(
            f"{label}.{kind} must be [start, stop, n] with start and stop vectors and n an "
            f"integer from 1 to {max_values}, got {args!r}"
        )
    start, stop = np.array(_vector(label, args[0])), np.array(_vector(label, args[1]))
    if kind == "logspace":
        if not (np.all(start > 0) and np.all(stop > 0)):
            raise ConfigError(
                f"{label}.logspace takes the end values (like numpy.geomspace), every "
                f"component positive: got {args!r}"
            )
        raw = np.geomspace(start, stop, args[2])
    else:
        raw = np.linspace(start, stop, args[2])
    return [(float(f"{r[0]:.12g}"), float(f"{r[1]:.12g}"), float(f"{r[2]:.12g}")) for r in raw]


def _make_axis(
    field: str,
    raw: Any,
    obstacle: int | None,
    source: str,
    plant: bool = False,
) -> ScenarioAxis:
    axis = ScenarioAxis(field, (), obstacle, plant)
    label = f"{source}: grid scenario {axis.key}"
    if axis.vector:
        values: list[Any] = _vector_values(label, raw, MAX_AXIS_VALUES)
    else:
        try:
            listed = axis_values(f"scenario {axis.key}", raw, source)
        except ConfigError as exc:
            if str(exc).startswith(source):
                raise
            raise ConfigError(f"{source}: {exc}") from None
        values = [_number(label, v) for v in listed]
    if not values:
        raise ConfigError(f"{label}: needs at least one value")
    if len(values) > MAX_AXIS_VALUES:
        raise ConfigError(f"{label}: {len(values)} values; the limit is {MAX_AXIS_VALUES}")
    seen: set[Any] = set()
    for v in values:
        if v in seen:
            raise ConfigError(f"{label}: {list(v) if axis.vector else v!r} appears more than once")
        seen.add(v)
    return ScenarioAxis(field, tuple(values), obstacle, plant)


def axes_from_dict(
    table: Any, source: str = "grid"
) -> tuple[tuple[ScenarioAxis, ...], tuple[tuple[str, ...], ...]]:
    """The axes and zip groups of a ``[grid.scenario]`` table (see ``docs/grids.md``)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [grid.scenario] must be a table, got {table!r}")
    allowed = (*SCALAR_FIELDS, *MOTION_FIELDS, *VECTOR_FIELDS, "obstacles", "plant", "zip")
    refuse_unknown_keys(table, allowed, f"{source}: [grid.scenario] cannot sweep")
    axes: list[ScenarioAxis] = []
    for name, raw in table.items():
        if name not in ("obstacles", "plant", "zip"):
            axes.append(_make_axis(name, raw, None, source))
    axes += _plant_axes(table.get("plant", {}), source)
    obstacle_tables = table.get("obstacles", [])
    if not isinstance(obstacle_tables, list) or not all(
        isinstance(t, dict) for t in obstacle_tables
    ):
        raise ConfigError(
            f"{source}: grid scenario obstacles must be tables ([[grid.scenario.obstacles]])"
        )
    obstacle_keys = ("obstacle", *OBSTACLE_SCALARS, *OBSTACLE_VECTORS)
    for position, obstacle_table in enumerate(obstacle_tables):
        refuse_unknown_keys(
            obstacle_table,
            obstacle_keys,
            f"{source}: grid scenario obstacles[{position}]: cannot sweep",
        )
        index = obstacle_table.get("obstacle", position)
        if isinstance(index, bool) or not isinstance(index, int) or index < 0:
            raise ConfigError(
                f"{source}: grid scenario obstacles[{position}]: obstacle must be an index "
                f"0, 1, ..., got {index!r}"
            )
        for name, raw in obstacle_table.items():
            if name != "obstacle":
                axes.append(_make_axis(name, raw, index, source))
    keys = [axis.key for axis in axes]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise ConfigError(f"{source}: grid scenario sweeps {', '.join(twice)} twice")
    for top, inner in (("obstacle_phase", "phase"), ("obstacle_offset", "offset")):
        if top in keys and f"obstacles[0].{inner}" in keys:
            raise ConfigError(
                f"{source}: grid scenario sweeps obstacle 0's {inner} twice ({top} and "
                f"obstacles[0].{inner}); give one"
            )
    zipped = _zip_groups(table.get("zip", []), axes, source)
    if not axes and zipped:
        raise ConfigError(f"{source}: grid scenario zip without axes")
    return tuple(axes), zipped


def _plant_axes(table: Any, source: str) -> list[ScenarioAxis]:
    """The axes of a ``[grid.scenario.plant]`` table."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [grid.scenario.plant] must be a table, got {table!r}")
    refuse_unknown_keys(table, PLANT_KEYS, f"{source}: [grid.scenario.plant] cannot sweep")
    return [_make_axis(name, raw, None, source, plant=True) for name, raw in table.items()]


def _zip_groups(raw: Any, axes: Sequence[ScenarioAxis], source: str) -> tuple[tuple[str, ...], ...]:
    if not isinstance(raw, list) or not all(
        isinstance(g, list) and g and all(isinstance(k, str) for k in g) for g in raw
    ):
        raise ConfigError(
            f"{source}: grid scenario zip must be a list of lists of axis names, e.g. "
            f'zip = [["t_move", "t_end"]], got {raw!r}'
        )
    lengths = {axis.key: len(axis.values) for axis in axes}
    used: set[str] = set()
    for group in raw:
        for key in group:
            if key not in lengths:
                raise ConfigError(
                    f"{source}: grid scenario zip names {key!r}, not an axis; axes: "
                    f"{', '.join(lengths) or 'none'}"
                )
            if key in used:
                raise ConfigError(f"{source}: grid scenario zip names {key!r} twice")
            used.add(key)
        if len({lengths[k] for k in group}) > 1:
            sizes = ", ".join(f"{k} {lengths[k]}" for k in group)
            raise ConfigError(
                f"{source}: grid scenario zip {group}: the axes need the same length ({sizes})"
            )
    return tuple(tuple(group) for group in raw)


def _groups(
    axes: Sequence[ScenarioAxis], zipped: Sequence[Sequence[str]]
) -> list[list[ScenarioAxis]]:
    """The crossed groups in order: a zip group at the place of its first axis."""
    group_of = {key: tuple(group) for group in zipped for key in group}
    by_key = {axis.key: axis for axis in axes}
    out: list[list[ScenarioAxis]] = []
    placed: set[tuple[str, ...]] = set()
    for axis in axes:
        group = group_of.get(axis.key, (axis.key,))
        if group not in placed:
            placed.add(group)
            out.append([by_key[k] for k in group])
    return out


def axes_point_count(axes: Sequence[ScenarioAxis], zipped: Sequence[Sequence[str]]) -> int:
    """Number of scenario points (1 without axes)."""
    return math.prod(len(group[0].values) for group in _groups(axes, zipped))


def feature_names_of(axes: Sequence[ScenarioAxis]) -> tuple[str, ...]:
    """Every axis's feature columns, in axis order."""
    return tuple(name for axis in axes for name in axis.feature_names)


def _apply(base: Scenario, settings: Sequence[tuple[ScenarioAxis, Any]]) -> Scenario:
    """``base`` with each axis set to its value, validated through ``Scenario.replace``."""
    changes: dict[str, Any] = {}
    per_obstacle: dict[int, dict[str, Any]] = {}
    plant: dict[str, Any] = {}
    for axis, value in settings:
        plain = list(value) if axis.vector else value
        if axis.plant:
            plant[axis.field] = plain
        elif axis.field in MOTION_FIELDS:
            motion = changes.setdefault("motion", base.motion.as_dict())
            motion[axis.field.removeprefix("motion_")] = plain
        elif axis.obstacle is None:
            changes[axis.field] = plain
        else:
            per_obstacle.setdefault(axis.obstacle, {})[axis.field] = plain
    if per_obstacle:
        specs = base.obstacle_specs()
        beyond = sorted(i for i in per_obstacle if i >= len(specs))
        if beyond:
            raise ConfigError(
                f"obstacle {beyond[0]} is swept but the scenario has {len(specs)} obstacle(s)"
            )
        if not base.obstacles and set(per_obstacle[0]) <= {"phase", "offset"}:
            # the implicit obstacle 0: keep the scenario's own form (and its hash)
            for name, value in per_obstacle[0].items():
                changes[f"obstacle_{name}"] = value
        else:
            tables = [spec.as_dict() for spec in specs]
            for index, fields in per_obstacle.items():
                tables[index].update(fields)
            changes["obstacles"] = tables
            if not base.obstacles:  # obstacle 0 moves into the list
                changes.setdefault("obstacle_phase", 0.5)
                changes.setdefault("obstacle_offset", [0.0, 0.0, 0.0])
    if plant:
        changes["plant"] = {**base.plant.as_dict(), **plant}
    return base.replace(**changes)


def points_of(
    axes: Sequence[ScenarioAxis],
    zipped: Sequence[Sequence[str]],
    base: Scenario,
    *,
    source: str = "grid",
) -> list[ScenarioPoint]:
    """Every point of the axes applied to ``base`` (see ``grids.scenario_points``)."""
    if not axes:
        return [ScenarioPoint(base, {})]
    groups = _groups(axes, zipped)
    points = []
    for choice in itertools.product(*(range(len(group[0].values)) for group in groups)):
        settings = [
            (axis, axis.values[i])
            for group, i in zip(groups, choice, strict=True)
            for axis in group
        ]
        features: dict[str, float] = {}
        for axis, value in settings:
            features.update(axis.features(value))
        ordered = {name: features[name] for name in feature_names_of(axes)}
        try:
            scenario = _apply(base, settings)
        except ConfigError as exc:
            where = ", ".join(
                f"{axis.key} = {list(value) if axis.vector else value}" for axis, value in settings
            )
            raise ConfigError(f"{source}: scenario point ({where}): {exc}") from None
        points.append(ScenarioPoint(scenario, ordered))
    return points


__all__ = [
    "COMPONENTS",
    "MOTION_FIELDS",
    "OBSTACLE_SCALARS",
    "OBSTACLE_VECTORS",
    "PLANT_SCALARS",
    "PLANT_VECTORS",
    "SCALAR_FIELDS",
    "VECTOR_FIELDS",
    "ScenarioAxis",
    "ScenarioPoint",
    "axes_from_dict",
    "axes_point_count",
    "feature_names_of",
    "points_of",
]
