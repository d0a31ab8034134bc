"""JSON that cbfsweep reads: bounded in size and depth, checked against the shape it expects.

Every JSON a command reads back (a family folder's files, ``--validation``, a model's metadata,
a stored scenario) goes through :func:`parse_json` or :func:`read_json_file`, then
:func:`check_shape`, so a file that is not what its command writes is refused in one line
naming the file and the field, never a traceback deep in the code that uses it.

A shape is written with plain values:

- ``"number"`` (int or float, not bool), ``"integer"``, ``"string"``, ``"boolean"``, ``"any"``;
  a trailing ``"?"`` also allows ``null`` (``"number?"``);
- ``[shape]``: a list whose every item has ``shape``;
- ``{"key": shape, "other?": shape}``: an object with these keys (``?``: optional), others
  allowed; ``{"*": shape}``: an object whose every value has ``shape``.
"""

from __future__ import annotations

import json
import stat
from pathlib import Path
from typing import Any

from ..exceptions import CbfsweepError, ConfigError

#: Largest JSON text read [bytes]: far above any file cbfsweep writes (a family's build.json
#: of 10⁴ searches is about 5 MB).
MAX_JSON_BYTES = 64 * 2**20
#: Deepest nesting of arrays and objects read; cbfsweep writes at most 4 levels.
MAX_JSON_DEPTH = 32

_SCALARS = {
    "number": "a number",
    "integer": "an integer",
    "string": "a string",
    "boolean": "true or false",
    "any": "a value",
}


def parse_json(text: str | bytes, *, source: str, error: type[CbfsweepError] = ConfigError) -> Any:
    """The value of the JSON ``text``, refused past :data:`MAX_JSON_BYTES` or
    :data:`MAX_JSON_DEPTH`.

    Raises:
        ``error``: ``"<source>: ..."``, one line: too large, too deep, or not JSON.
    """
    if len(text) > MAX_JSON_BYTES:
        raise error(f"{source}: {len(text)} bytes of JSON, more than the {MAX_JSON_BYTES} read")
    try:
        value = json.loads(text)
    except RecursionError:
        raise error(f"{source}: JSON nested deeper than {MAX_JSON_DEPTH} levels") from None
    except (ValueError, TypeError) as exc:  # JSONDecodeError and UnicodeDecodeError included
        raise error(f"{source}: not valid JSON ({exc})") from None
    depth = json_depth(value)
    if depth > MAX_JSON_DEPTH:
        raise error(f"{source}: JSON nested {depth} levels deep, more than {MAX_JSON_DEPTH}")
    return value


def read_json_file(
    path: Path | str, *, error: type[CbfsweepError] = ConfigError, label: str | None = None
) -> Any:
    """The value of the JSON file ``path`` (a regular file, bounded as :func:`parse_json`).

    Raises:
        ``error``: ``"<label>: ..."`` (default label: the path): no such file, not a regular
            file, unreadable, too large, too deep, or not JSON.
    """
    path = Path(path)
    name = label if label is not None else str(path)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise error(f"{name}: no such file") from None
    except OSError as exc:
        raise error(f"{name}: cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        raise error(f"{name}: is not a regular file")
    try:
        with path.open("rb") as handle:
            text = handle.read(MAX_JSON_BYTES + 1)
    except OSError as exc:
        raise error(f"{name}: cannot read: {exc.strerror or exc}") from None
    if len(text) > MAX_JSON_BYTES:
        raise error(f"{name}: larger than the {MAX_JSON_BYTES} bytes of JSON read")
    return parse_json(text, source=name, error=error)


def json_depth(value: Any) -> int:
    """Nesting depth of a parsed JSON value (a scalar: 0, ``[]``: 1), without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children: Any = item.values()
        elif isinstance(item, list):
            children = item
        else:
            deepest = max(deepest, depth)
            continue
        deepest = max(deepest, depth + 1)
        stack.extend((child, depth + 1) for child in children)
    return deepest


def shape_problem(value: Any, shape: Any, field: str = "") -> str | None:
    """Where and how ``value`` differs from ``shape`` (module docstring), or None.

    The answer names the field (``per_search[3].r_o``), what was expected and what is there.
    """
    if isinstance(shape, str):
        nullable = shape.endswith("?")
        kind = shape.rstrip("?")
        if value is None and nullable:
            return None
        if _is_scalar(value, kind):
            return None
        expected = _SCALARS[kind] + (" or null" if nullable else "")
        return f"{field or 'the value'}: expected {expected}, got {_describe(value)}"
    if isinstance(shape, list):
        if not isinstance(value, list):
            return f"{field or 'the value'}: expected a list, got {_describe(value)}"
        for index, item in enumerate(value):
            problem = shape_problem(item, shape[0], f"{field}[{index}]")
            if problem is not None:
                return problem
        return None
    if not isinstance(value, dict):
        return f"{field or 'the value'}: expected an object, got {_describe(value)}"
    prefix = f"{field}." if field else ""
    if set(shape) == {"*"}:
        for key, item in value.items():
            problem = shape_problem(item, shape["*"], f"{prefix}{key}")
            if problem is not None:
                return problem
        return None
    for key, item_shape in shape.items():
        optional = key.endswith("?")
        name = key.rstrip("?")
        if name not in value:
            if optional:
                continue
            return f"{prefix}{name}: missing"
        problem = shape_problem(value[name], item_shape, f"{prefix}{name}")
        if problem is not None:
            return problem
    return None


def check_shape(
    value: Any,
    shape: Any,
    *,
    source: str,
    error: type[CbfsweepError] = ConfigError,
    field: str = "",
) -> Any:
    """``value`` (at ``field`` of its file) if it has ``shape``, else
    ``error("<source>: <field>: expected ..., got ...")``."""
    problem = shape_problem(value, shape, field)
    if problem is not None:
        raise error(f"{source}: {problem}")
    return value


def _is_scalar(value: Any, kind: str) -> bool:
    if kind == "any":
        return True
    if kind == "boolean":
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    if kind == "integer":
        return isinstance(value, int)
    if kind == "number":
        return isinstance(value, int | float)
    return isinstance(value, str)


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "a list"
    text = json.dumps(value)
    return f"{type(value).__name__} {text if len(text) <= 40 else text[:37] + '...'}"


__all__ = [
    "MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
    "check_shape",
    "json_depth",
    "parse_json",
    "read_json_file",
    "shape_problem",
]
