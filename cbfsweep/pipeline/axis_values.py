"""The values of one grid axis: a list of numbers or a ``linspace``/``logspace`` range table.

Shared by :mod:`cbfsweep.pipeline.grids` (r_o, k1, k2, p1, p2) and
:mod:`cbfsweep.pipeline.scenario_axes` (swept scenario fields).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..exceptions import ConfigError

#: Most values one axis (r_o, k1, k2, p1, p2) of a grid may have.
MAX_AXIS_VALUES = 10_000


def significant(x: float) -> float:
    """x rounded to 12 significant digits, so range endpoints give stable run ids."""
    return float(f"{x:.12g}")


def axis_values(name: str, value: Any, source: str) -> list[float]:
    """A list of numbers, or ``{linspace = [a, b, n]}`` / ``{logspace = [a, b, n]}``."""
    if isinstance(value, list):
        return list(value)
    if isinstance(value, dict):
        if len(value) != 1 or next(iter(value)) not in ("linspace", "logspace"):
            raise ConfigError(
                f"{source}: grid {name} must be a list or {{linspace = [a, b, n]}} or "
                f"{{logspace = [a, b, n]}}, got {value!r}"
            )
        kind, args = next(iter(value.items()))
        if (
            not isinstance(args, list)
            or len(args) != 3
            or any(isinstance(a, bool) or not isinstance(a, (int, float)) for a in args[:2])
            or isinstance(args[2], bool)
            or not isinstance(args[2], int)
            or args[2] < 1
        ):
            raise ConfigError(
                f"{source}: grid {name}.{kind} must be [start, stop, n] with n a positive "
                f"integer, got {args!r}"
            )
        if args[2] > MAX_AXIS_VALUES:
            raise ConfigError(
                f"{source}: grid {name}.{kind}: {args[2]} values; the limit is "
                f"{MAX_AXIS_VALUES} (grids.MAX_AXIS_VALUES)"
            )
        try:
            start, stop, n = float(args[0]), float(args[1]), int(args[2])
        except OverflowError:
            raise ConfigError(
                f"{source}: grid {name}.{kind}: {args!r} holds a number too large"
            ) from None
        if kind == "logspace":
            if not (start > 0 and stop > 0 and math.isfinite(start) and math.isfinite(stop)):
                raise ConfigError(
                    f"{source}: grid {name}.logspace takes the end values (like numpy.geomspace), "
                    f"not exponents, and they must be positive: got {args!r}"
                )
            raw = np.geomspace(start, stop, n)
        else:
            raw = np.linspace(start, stop, n)
        return [significant(float(x)) for x in raw]
    raise ConfigError(f"{source}: grid {name} must be a list or a range table, got {value!r}")
