"""Scenario features: the values a scenario gives for the feature columns of a family table.

The names are those a scenario axis writes (:mod:`cbfsweep.pipeline.scenario_axes`, the owner of
the naming; docs/grids.md): a scalar field of :class:`Scenario` that an axis may sweep
(``t_move``), a component of a vector field (``obstacle_offset_x``), or a field of obstacle i of
``Scenario.obstacle_specs()`` (``obstacle1_phase``, ``obstacle1_velocity_z``). This module reads
them back from a scenario (what ``predict --scenario FILE`` does for a family model) and says in
which fields two scenarios differ beyond a model's learned features.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from ..core.config import Scenario
from ..exceptions import ConfigError
from .dataset import scenario_differences
from .scenario_axes import (
    COMPONENTS,
    MOTION_FIELDS,
    OBSTACLE_SCALARS,
    OBSTACLE_VECTORS,
    PLANT_SCALARS,
    PLANT_VECTORS,
    SCALAR_FIELDS,
    VECTOR_FIELDS,
)

_COMPONENTS = COMPONENTS
_OBSTACLE_FEATURE = re.compile(r"obstacle(\d+)_([a-z]+)(?:_([xyz]))?")


#: The obstacle index of a plant field's feature path (the plant is no obstacle).
PLANT = -1


def _feature_path(name: str) -> tuple[int | None, str, int | None] | None:
    """Where a feature column lives: (obstacle index, :data:`PLANT` or None, field, component
    or None).

    The names are the columns a scenario axis writes (docs/grids.md): a scalar field an axis
    may sweep (``t_move``; ``scenario_axes.SCALAR_FIELDS``), a component of a vector field
    (``obstacle_offset_x``), a field of the plant (``payload_mass``,
    ``obstacle_centre_error_x``), or a field of obstacle i of ``Scenario.obstacle_specs()``
    (``obstacle1_phase``, ``obstacle1_velocity_z``). None for any other name.
    """
    if name in SCALAR_FIELDS or name in MOTION_FIELDS:
        return None, name, None
    if name in PLANT_SCALARS:
        return PLANT, name, None
    stem, _, component = name.rpartition("_")
    if stem in VECTOR_FIELDS and component in _COMPONENTS:
        return None, stem, _COMPONENTS.index(component)
    if stem in PLANT_VECTORS and component in _COMPONENTS:
        return PLANT, stem, _COMPONENTS.index(component)
    match = _OBSTACLE_FEATURE.fullmatch(name)
    if match is None:
        return None
    index, attribute, axis = int(match[1]), match[2], match[3]
    if attribute in OBSTACLE_SCALARS and axis is None:
        return index, attribute, None
    if attribute in OBSTACLE_VECTORS and axis is not None:
        return index, attribute, _COMPONENTS.index(axis)
    return None


def is_scenario_feature(name: str) -> bool:
    """Whether ``name`` is a feature a scenario can give (see :func:`_feature_path`)."""
    return _feature_path(name) is not None


def scenario_feature_values(scenario: Scenario, names: Sequence[str]) -> dict[str, float]:
    """The values of the scenario features ``names`` (not r_o) in ``scenario``.

    Raises:
        ConfigError: A name no scenario gives, or one this scenario leaves unset (an
            obstacle it does not have, a phase of an obstacle placed by its centre).
    """
    unknown = [name for name in names if not is_scenario_feature(name)]
    if unknown:
        raise ConfigError(
            f"the feature(s) {', '.join(unknown)} are not scenario features; a feature is a "
            "numeric scenario field (t_move), a vector component (obstacle_offset_x) or an "
            "obstacle's field (obstacle1_phase, obstacle1_velocity_x)"
        )
    out = {}
    for name in names:
        path = _feature_path(name)
        assert path is not None
        index, attribute, axis = path
        owner: Any = scenario
        if index == PLANT:
            owner = scenario.plant
        elif index is not None:
            specs = scenario.obstacle_specs()
            if index >= len(specs):
                raise ConfigError(
                    f"feature {name}: the scenario has {len(specs)} obstacle(s), no obstacle "
                    f"{index}"
                )
            owner = specs[index]
        elif attribute in MOTION_FIELDS:
            owner, attribute = scenario.motion, attribute.removeprefix("motion_")
        value = getattr(owner, attribute)
        if isinstance(value, tuple) and axis is None:  # friction: one value for every joint
            value = value[0] if len(value) == 1 else None
        if value is not None and axis is not None:
            value = value[axis]
        if value is None:
            raise ConfigError(f"feature {name}: the scenario does not set it")
        out[name] = float(value)
    return out


def unlearned_differences(
    given: Scenario, trained: Scenario, features: Sequence[str]
) -> dict[str, tuple[Any, Any]]:
    """The fields in which ``given`` differs from ``trained`` outside the learned features.

    A vector field may differ in its learned components; the obstacles (``obstacles``, or
    obstacle 0's ``obstacle_phase`` / ``obstacle_offset``) in their learned fields.
    """
    learned = set(features)
    out = {}
    for name, (mine, theirs) in scenario_differences(given, trained).items():
        if name in learned:
            continue
        if name == "plant":
            if _same_plant(given, trained, learned):
                continue
        elif name in ("obstacles", "obstacle_phase", "obstacle_offset"):
            if _same_obstacles(given, trained, learned):
                continue
        elif name == "motion" and isinstance(mine, dict) and isinstance(theirs, dict):
            learned_keys = {f.removeprefix("motion_") for f in MOTION_FIELDS if f in learned}
            if _without(mine, learned_keys) == _without(theirs, learned_keys):
                continue
        elif (
            isinstance(mine, list)
            and isinstance(theirs, list)
            and len(mine) == len(theirs) == 3
            and all(
                a == b or f"{name}_{c}" in learned
                for a, b, c in zip(mine, theirs, _COMPONENTS, strict=True)
            )
        ):
            continue
        out[name] = (mine, theirs)
    return out


def _same_plant(given: Scenario, trained: Scenario, learned: set[str]) -> bool:
    """Whether the two scenarios' plants agree in every field but the learned ones."""
    mine, theirs = given.plant.as_dict(), trained.plant.as_dict()
    for key in set(mine) | set(theirs):
        if mine.get(key) == theirs.get(key):
            continue
        if key in PLANT_VECTORS:
            x, y = mine.get(key, [0.0, 0.0, 0.0]), theirs.get(key, [0.0, 0.0, 0.0])
            pairs = zip(x, y, _COMPONENTS, strict=True)
            if all(u == v or f"{key}_{c}" in learned for u, v, c in pairs):
                continue
        if key not in learned:
            return False
    return True


def _without(motion: dict[str, Any], keys: set[str]) -> dict[str, Any]:
    """A motion's JSON form without ``keys`` (and 1, the default, for a time scale)."""
    return {k: v for k, v in motion.items() if k not in keys and (k, v) != ("time_scale", 1.0)}


def _same_obstacles(given: Scenario, trained: Scenario, learned: set[str]) -> bool:
    """Whether the two scenarios' obstacles agree in every field but the learned ones."""
    mine, theirs = given.obstacle_specs(), trained.obstacle_specs()
    if len(mine) != len(theirs):
        return False
    for index, (a, b) in enumerate(zip(mine, theirs, strict=True)):
        for attribute in ("radius", "phase", "centre", "offset", "velocity"):
            x, y = getattr(a, attribute), getattr(b, attribute)
            if x == y:
                continue
            if x is None or y is None:
                return False
            if attribute in ("radius", "phase"):
                if f"obstacle{index}_{attribute}" not in learned and not (
                    index == 0 and attribute == "phase" and "obstacle_phase" in learned
                ):
                    return False
                continue
            for c, (u, v) in zip(_COMPONENTS, zip(x, y, strict=True), strict=True):
                top = index == 0 and attribute == "offset" and f"obstacle_offset_{c}" in learned
                if u != v and f"obstacle{index}_{attribute}_{c}" not in learned and not top:
                    return False
    return True


__all__ = ["is_scenario_feature", "scenario_feature_values", "unlearned_differences"]
