"""Frozen, validated configuration: the scenario, one run's parameters, and the only TOML reader.

Every number of the default scenario (``docs/scenario.md``) is a field of :class:`Scenario`;
a TOML file's ``[scenario]`` table overrides any of them. The names live in four modules of one
concept each and are importable from here: the scenario's parts
(:mod:`~cbfsweep.core.scenario_parts`), the scenario (:mod:`~cbfsweep.core.scenario`), the TOML
reader (:mod:`~cbfsweep.core.toml_reader`) and a run's parameters and ids
(:mod:`~cbfsweep.core.run_spec`).
"""

from __future__ import annotations

from .run_spec import SIMULATION_VERSION, RunSpec, run_id, run_stamp, scenario_hash
from .scenario import Scenario, scenario_from_dict
from .scenario_parts import (
    BODY_MODES,
    IDENTITY,
    INERTIA,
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
    run_memory_bytes,
)
from .toml_reader import MAX_TOML_BYTES, load_scenario, read_toml

__all__ = [
    "BODY_MODES",
    "IDENTITY",
    "INERTIA",
    "INTEGRATORS",
    "MAX_BODIES",
    "MAX_OBSTACLES",
    "MAX_RUN_BYTES",
    "MAX_TOML_BYTES",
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
    "run_stamp",
    "scenario_from_dict",
    "scenario_hash",
]
