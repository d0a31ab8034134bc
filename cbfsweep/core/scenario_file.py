"""A scenario written as TOML: the file that :func:`~cbfsweep.core.config.load_scenario`
reads back as the same scenario (``cbfsweep falsify --out`` writes its worst case so).

Every field of :meth:`Scenario.as_dict` is written: scalars and lists under ``[scenario]``,
then ``[scenario.plant]``, ``[scenario.motion]`` (a motion file by its absolute path),
``[[scenario.bodies]]`` and ``[[scenario.obstacles]]``. Floats are written by ``repr``, which
TOML reads back to the same float.
"""

from __future__ import annotations

import json
from typing import Any

from .config import Scenario


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: the same escapes as JSON's
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def _lines(table: dict[str, Any]) -> list[str]:
    return [f"{key} = {_value(value)}" for key, value in table.items() if value is not None]


def scenario_toml(scenario: Scenario, comment: str = "") -> str:
    """The TOML text of ``scenario`` (``comment``: lines put first, each after ``# ``)."""
    values = scenario.as_dict()
    plant = values.pop("plant", None)
    motion = values.pop("motion", None)
    bodies = values.pop("bodies", None)
    obstacles = values.pop("obstacles", None)
    out = [f"# {line}" for line in comment.splitlines()]
    out += ["[scenario]", *_lines(values)]
    if plant:
        out += ["", "[scenario.plant]", *_lines(plant)]
    if motion:
        out += ["", "[scenario.motion]", *_lines(motion)]
    if isinstance(bodies, str):
        out.insert(out.index("[scenario]") + 1, f"bodies = {_value(bodies)}")
    elif bodies:
        for body in bodies:
            out += ["", "[[scenario.bodies]]", *_lines(body)]
    for obstacle in obstacles or ():
        out += ["", "[[scenario.obstacles]]", *_lines(obstacle)]
    return "\n".join(out) + "\n"


__all__ = ["scenario_toml"]
