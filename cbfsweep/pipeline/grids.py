"""Grids of runs: obstacle radii × ECBF gain pairs, the builtin ones and TOML grid files.

A :class:`Grid` crosses every radius r_o with every gain pair (κ1, κ2). The gain pairs are
either the cross product of ``k1s`` and ``k2s`` or, with ``paired``, the two lists zipped
(what the pole form produces: real ECBF poles −p1, −p2 give κ1 = p1·p2 and κ2 = p1 + p2).
See ``docs/grids.md``.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.config import RunSpec, Scenario, read_toml
from ..exceptions import ConfigError, refuse_unknown_keys
from .axis_values import MAX_AXIS_VALUES, axis_values, significant
from .scenario_axes import (
    ScenarioAxis,
    ScenarioPoint,
    axes_from_dict,
    axes_point_count,
    feature_names_of,
    points_of,
)

logger = logging.getLogger(__name__)

#: The gain values of the paper's 1764-run sweep (14 values; the paper prints 13, without 20).
PAPER_GAINS: tuple[float, ...] = (1, 3, 5, 10, 15, 20, 25, 30, 40, 50, 60, 70, 80, 100)
#: The paper's obstacle radii [m] (9 values; the paper prints 8, without 0.15).
PAPER_RADII: tuple[float, ...] = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6)

_GRID_KEYS = ("name", "r_o", "k1", "k2", "p1", "p2", "paired", "scenario")

#: Most runs one grid may have (the paper's has 1764).
MAX_GRID_RUNS = 1_000_000
#: Most scenario points one family may have (the default family has 9): every point is
#: validated as a Scenario before any run, about 0.4 ms each (10 000: 4 s).
MAX_SCENARIO_POINTS = 10_000
#: Default ratio between neighbouring gains of a validation's local grid (``validate``).
LOCAL_FACTOR = 1.5


def _values(name: str, values: Iterable[Any], unit: str = "") -> tuple[float, ...]:
    label = f"{name} [{unit}]" if unit else name
    out = []
    for value in values:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
            raise ConfigError(f"grid {label}: values must be numbers, got {value!r}")
        try:
            value = float(value)
        except OverflowError:  # an integer beyond the float range (TOML allows any)
            value = math.inf
        if not math.isfinite(value) or value <= 0.0:
            raise ConfigError(f"grid {label}: values must be positive and finite, got {value!r}")
        out.append(value)
    if not out:
        raise ConfigError(f"grid {label}: needs at least one value")
    if len(out) > MAX_AXIS_VALUES:
        raise ConfigError(
            f"grid {label}: {len(out)} values; the limit is {MAX_AXIS_VALUES} "
            "(grids.MAX_AXIS_VALUES)"
        )
    return tuple(out)


def _no_duplicates(name: str, values: Sequence[Any]) -> None:
    seen = set()
    for value in values:
        if value in seen:
            raise ConfigError(f"grid {name}: {value!r} appears more than once")
        seen.add(value)


@dataclass(frozen=True)
class Grid:
    """A named set of runs: every radius with every gain pair.

    Attributes:
        name: Label stored with the sweep (``paper``, a file's stem, ...).
        radii: Obstacle radii r_o [m], positive, distinct.
        k1s: ECBF gains κ1 on h [1/s²], positive.
        k2s: ECBF gains κ2 on ḣ [1/s], positive.
        paired: False: the gain pairs are k1s × k2s (each list distinct). True: the pairs are
            zip(k1s, k2s) (equal lengths, distinct pairs).
        scenario_axes: Scenario fields swept as well (``[grid.scenario]``), in order; the
            grid's runs are repeated at every scenario point (:func:`scenario_points`). Empty:
            one point, the base scenario.
        scenario_zip: Groups of axis keys (:attr:`ScenarioAxis.key`) that are zipped rather
            than crossed (equal lengths); every other axis is crossed.
    """

    name: str
    radii: tuple[float, ...]
    k1s: tuple[float, ...]
    k2s: tuple[float, ...]
    paired: bool = False
    scenario_axes: tuple[ScenarioAxis, ...] = field(default=())
    scenario_zip: tuple[tuple[str, ...], ...] = field(default=())

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ConfigError(f"grid name must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "radii", _values("r_o", self.radii, "m"))
        object.__setattr__(self, "k1s", _values("k1", self.k1s))
        object.__setattr__(self, "k2s", _values("k2", self.k2s))
        _no_duplicates("r_o", self.radii)
        if self.paired:
            if len(self.k1s) != len(self.k2s):
                raise ConfigError(
                    f"paired grid: k1 and k2 need the same length, got {len(self.k1s)} "
                    f"and {len(self.k2s)}"
                )
            _no_duplicates("(k1, k2)", list(zip(self.k1s, self.k2s, strict=True)))
        else:
            _no_duplicates("k1", self.k1s)
            _no_duplicates("k2", self.k2s)
        object.__setattr__(self, "scenario_axes", tuple(self.scenario_axes))
        object.__setattr__(self, "scenario_zip", tuple(tuple(g) for g in self.scenario_zip))
        points = axes_point_count(self.scenario_axes, self.scenario_zip)
        if points > MAX_SCENARIO_POINTS:
            raise ConfigError(
                f"grid {self.name}: {points} scenario points; the limit is "
                f"{MAX_SCENARIO_POINTS} (grids.MAX_SCENARIO_POINTS)"
            )
        if len(self) * points > MAX_GRID_RUNS:
            raise ConfigError(
                f"grid {self.name}: {len(self) * points} runs; the limit is {MAX_GRID_RUNS} "
                "(grids.MAX_GRID_RUNS)"
            )

    @property
    def n_points(self) -> int:
        """Scenario points of the grid (1 without scenario axes)."""
        return axes_point_count(self.scenario_axes, self.scenario_zip)

    @property
    def total_runs(self) -> int:
        """Runs of the whole grid: ``len(grid)`` (one point's) × :attr:`n_points`."""
        return len(self) * self.n_points

    @property
    def gain_pairs(self) -> list[tuple[float, float]]:
        """The (κ1, κ2) pairs, in order."""
        if self.paired:
            return list(zip(self.k1s, self.k2s, strict=True))
        return list(itertools.product(self.k1s, self.k2s))

    def specs(self) -> list[RunSpec]:
        """Every run of the grid, ordered by r_o, then the gain pairs."""
        return [RunSpec(r_o, k1, k2) for r_o in self.radii for k1, k2 in self.gain_pairs]

    def __len__(self) -> int:
        """Runs at one scenario point: radii × gain pairs (see :attr:`total_runs`)."""
        pairs = len(self.k1s) if self.paired else len(self.k1s) * len(self.k2s)
        return len(self.radii) * pairs

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (what the ``sweeps`` table stores as ``grid_json``)."""
        out: dict[str, Any] = {
            "name": self.name,
            "r_o": list(self.radii),
            "k1": list(self.k1s),
            "k2": list(self.k2s),
            "paired": self.paired,
        }
        if self.scenario_axes:  # left out without axes: older sweeps' grid_json unchanged
            out["scenario_axes"] = [axis.as_dict() for axis in self.scenario_axes]
            out["scenario_zip"] = [list(group) for group in self.scenario_zip]
        return out

    def to_json(self) -> str:
        """Canonical JSON of :meth:`as_dict` (sorted keys, no spaces)."""
        return json.dumps(self.as_dict(), sort_keys=True, separators=(",", ":"))


def scenario_points(grid: Grid, base: Scenario) -> list[ScenarioPoint]:
    """Every scenario point of ``grid`` applied to ``base``, each validated as a Scenario.

    Order: the axes crossed as :func:`itertools.product` in their order in the grid (the last
    axis varies fastest); a zipped group moves together at the place of its first axis. A grid
    without axes gives one point, ``base`` with ``features == {}``.

    Raises:
        ConfigError: A point is not a valid scenario (e.g. ``t_move`` beyond ``t_end``), or an
            axis names an obstacle ``base`` does not have.
    """
    return points_of(grid.scenario_axes, grid.scenario_zip, base, source=f"grid {grid.name}")


def feature_names(grid: Grid) -> tuple[str, ...]:
    """The feature column names of ``grid``'s scenario axes, in axis order (docs/grids.md)."""
    return feature_names_of(grid.scenario_axes)


def pole_pairs(p1: Sequence[float], p2: Sequence[float]) -> tuple[list[float], list[float]]:
    """Gain lists (κ1, κ2) of the real ECBF poles −p1 × −p2: κ1 = p1·p2, κ2 = p1 + p2.

    s² + κ2 s + κ1 = (s + p1)(s + p2). Swapped poles give the same gains and appear once.
    """
    k1s: list[float] = []
    k2s: list[float] = []
    seen = set()
    poles1, poles2 = _values("p1", p1, "1/s"), _values("p2", p2, "1/s")
    if len(poles1) * len(poles2) > MAX_GRID_RUNS:
        raise ConfigError(
            f"grid p1 × p2: {len(poles1) * len(poles2)} pole pairs; the limit is "
            f"{MAX_GRID_RUNS} (grids.MAX_GRID_RUNS)"
        )
    for a, b in itertools.product(poles1, poles2):
        pair = (significant(a * b), significant(a + b))
        if pair not in seen:
            seen.add(pair)
            k1s.append(pair[0])
            k2s.append(pair[1])
    return k1s, k2s


BUILTIN: dict[str, Grid] = {
    "paper": Grid("paper", PAPER_RADII, PAPER_GAINS, PAPER_GAINS),
    "paper-printed": Grid(
        "paper-printed",
        tuple(r for r in PAPER_RADII if r != 0.15),
        tuple(k for k in PAPER_GAINS if k != 20),
        tuple(k for k in PAPER_GAINS if k != 20),
    ),
    # At both radii: (1, 1), (10, 1), (30, 1) collide; (1, 10), (1, 100), (10, 100) stall;
    # (10, 10), (30, 10), (30, 100) are good (measured, tests/test_sweep.py checks it).
    "smoke": Grid("smoke", (0.1, 0.3), (1, 10, 30), (1, 10, 100)),
}


def grid_from_dict(table: dict[str, Any], *, name: str, source: str = "grid") -> Grid:
    """Build a :class:`Grid` from a ``[grid]`` table (see ``docs/grids.md``)."""
    refuse_unknown_keys(table, _GRID_KEYS, f"{source}: unknown grid key(s)")
    if "r_o" not in table:
        raise ConfigError(f"{source}: the [grid] table needs r_o (the obstacle radii [m])")
    grid_name = table.get("name", name)
    radii = axis_values("r_o", table["r_o"], source)
    axes: tuple[ScenarioAxis, ...] = ()
    zipped: tuple[tuple[str, ...], ...] = ()
    if "scenario" in table:
        axes, zipped = axes_from_dict(table["scenario"], source)
    poles = "p1" in table or "p2" in table
    gains = "k1" in table or "k2" in table
    try:
        if poles:
            if gains or "paired" in table:
                raise ConfigError("give either p1 and p2 (pole form) or k1 and k2, not both")
            if "p1" not in table or "p2" not in table:
                raise ConfigError("the pole form needs both p1 and p2")
            k1s, k2s = pole_pairs(
                axis_values("p1", table["p1"], source), axis_values("p2", table["p2"], source)
            )
            return Grid(
                grid_name,
                tuple(radii),
                tuple(k1s),
                tuple(k2s),
                paired=True,
                scenario_axes=axes,
                scenario_zip=zipped,
            )
        if "k1" not in table or "k2" not in table:
            raise ConfigError("the [grid] table needs k1 and k2 (or the pole form p1 and p2)")
        paired = table.get("paired", False)
        if not isinstance(paired, bool):
            raise ConfigError(f"paired must be true or false, got {paired!r}")
        return Grid(
            grid_name,
            tuple(radii),
            tuple(axis_values("k1", table["k1"], source)),
            tuple(axis_values("k2", table["k2"], source)),
            paired=paired,
            scenario_axes=axes,
            scenario_zip=zipped,
        )
    except ConfigError as exc:
        if str(exc).startswith(source):
            raise
        raise ConfigError(f"{source}: {exc}") from None


def grid_from_file(path: Path | str) -> Grid:
    """The ``[grid]`` table of a TOML file (its ``[scenario]`` is read by ``load_scenario``)."""
    path = Path(path)
    document = read_toml(path)
    table = document.get("grid")
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: no [grid] table (see docs/grids.md)")
    return grid_from_dict(table, name=path.stem, source=str(path))


def load_grid(name_or_path: str) -> Grid:
    """A builtin grid by name (``paper``, ``paper-printed``, ``smoke``) or a TOML grid file."""
    if name_or_path in BUILTIN:
        return BUILTIN[name_or_path]
    if name_or_path.endswith(".toml") or Path(name_or_path).exists():
        return grid_from_file(name_or_path)
    raise ConfigError(
        f"unknown grid {name_or_path!r}; available: {', '.join(BUILTIN)}, or a FILE.toml"
    )


__all__ = [
    "BUILTIN",
    "MAX_AXIS_VALUES",
    "MAX_GRID_RUNS",
    "MAX_SCENARIO_POINTS",
    "PAPER_GAINS",
    "PAPER_RADII",
    "Grid",
    "ScenarioAxis",
    "ScenarioPoint",
    "feature_names",
    "grid_from_dict",
    "grid_from_file",
    "load_grid",
    "pole_pairs",
    "scenario_points",
]
