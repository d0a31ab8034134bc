"""What the desired motion is: the ``[scenario.motion]`` table, validated, without the robot.

Four kinds (``docs/scenario.md``, "Desired motion"):

- ``sweep`` (the default): one joint's quintic from the scenario's ``sweep_joint``,
  ``sweep_angle`` and ``t_move`` (:mod:`cbfsweep.core.trajectory`);
- ``waypoints``: joint vectors ``q`` [rad] at times ``t`` [s];
- ``cartesian``: tool-frame positions ``points`` [m] in the world (and optionally orientations
  ``rpy`` [rad], roll-pitch-yaw of the tool frame in the world) at times ``t`` [s];
- ``file``: a CSV or Parquet file (``path``) of ``t, q_1..q_n`` and optionally ``v_i, a_i``.

Times start at 0 and increase; ``time_scale`` (> 0, default 1) stretches every time of a
waypoint, Cartesian or file motion by that factor (velocities / s, accelerations / s²): the
same path, slower or faster, and a family axis (``motion_time_scale``). A file enters the
scenario by its content: ``sha256`` is taken when the spec is built (unless given, as in a
stored scenario), and the file is read and checked against it only when a simulator builds the
motion (:mod:`cbfsweep.core.motion`), so a stored scenario reads back without its file. This
module reads no file other than to hash it and imports neither Pinocchio nor the simulator.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..exceptions import ConfigError, refuse_unknown_keys

#: The kinds of motion.
MOTION_KINDS = ("sweep", "waypoints", "cartesian", "file")
#: Most points of a waypoint or Cartesian motion.
MAX_WAYPOINTS = 1000
#: Largest motion file read [bytes].
MAX_MOTION_FILE_BYTES = 1 << 28
#: Suffixes of a motion file: CSV, else Parquet.
MOTION_FILE_SUFFIXES = (".csv", ".parquet", ".pq")

#: The keys each kind takes (besides ``kind``); ``sha256`` is written by cbfsweep.
_KEYS = {
    "sweep": (),
    "waypoints": ("t", "q", "time_scale"),
    "cartesian": ("t", "points", "rpy", "time_scale"),
    "file": ("path", "sha256", "time_scale", "smoothing"),
}
_REQUIRED = {"sweep": (), "waypoints": ("t", "q"), "cartesian": ("t", "points"), "file": ("path",)}


def _number(name: str, value: Any, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"motion {name} must be a number [{unit}], got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f"motion {name} must be finite [{unit}], got {value!r}")
    return x


def _rows(name: str, value: Any, unit: str, width: int | None) -> tuple[tuple[float, ...], ...]:
    """A list of equally long number lists (``width`` of them, or any when None)."""
    if not isinstance(value, (list, tuple)) or not all(isinstance(r, (list, tuple)) for r in value):
        raise ConfigError(f"motion {name} must be a list of lists of numbers [{unit}]")
    rows = tuple(
        tuple(_number(f"{name}[{i}][{j}]", x, unit) for j, x in enumerate(row))
        for i, row in enumerate(value)
    )
    widths = {len(r) for r in rows}
    if width is not None and widths - {width}:
        raise ConfigError(f"motion {name} must hold {width} numbers per row [{unit}]")
    if len(widths) > 1 or 0 in widths:
        raise ConfigError(f"motion {name} rows must be equally long and not empty")
    return rows


def check_times(name: str, t: tuple[float, ...] | list[float]) -> None:
    """Refuse times that do not start at 0 or do not increase strictly (one line)."""
    if not t or t[0] != 0.0:
        raise ConfigError(f"motion {name} must start at 0 s, got {t[0] if t else 'none'}")
    for i in range(1, len(t)):
        if not t[i] > t[i - 1]:
            raise ConfigError(
                f"motion {name} must increase: {name}[{i}] = {t[i]} s after {t[i - 1]} s"
            )


def file_sha256(path: Path) -> str:
    """SHA-256 of a motion file's bytes (hex); one line for a missing or oversized file."""
    try:
        if not path.is_file():
            what = "not a regular file" if path.exists() else "no such file"
            raise ConfigError(f"motion path: {what}: {path}")
        size = path.stat().st_size
        if size > MAX_MOTION_FILE_BYTES:
            raise ConfigError(
                f"motion path: {path} has {size} bytes; at most {MAX_MOTION_FILE_BYTES}"
            )
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as exc:
        raise ConfigError(f"motion path: cannot read {path}: {exc}") from None


@dataclass(frozen=True)
class MotionSpec:
    """The desired motion of a scenario (the module docstring).

    Attributes:
        kind: One of :data:`MOTION_KINDS`.
        t: Times of the points [s], shape (K,), from 0, increasing (waypoints, cartesian).
        q: Joint vectors [rad], shape (K, nq) (waypoints).
        points: Tool-frame origins in the world [m], shape (K, 3) (cartesian).
        rpy: Tool-frame orientations, roll-pitch-yaw in the world [rad], shape (K, 3), or
            empty: position only (cartesian).
        path: The motion file (file), made absolute (relative to the working directory; a
            TOML file's is relative to the TOML, :func:`motion_from_table`).
        sha256: SHA-256 of the file's bytes (file); taken from the file when empty.
        time_scale: Factor on every time of the motion, > 0 (not the sweep's: its t_move).
        smoothing: A file of q only: None (the interpolating quintic spline), λ > 0 [s³] or
            ``"gcv"`` (λ by generalised cross-validation) for the cubic smoothing spline
            (:mod:`cbfsweep.core.motion_file`).
    """

    kind: str = "sweep"
    t: tuple[float, ...] = ()
    q: tuple[tuple[float, ...], ...] = ()
    points: tuple[tuple[float, ...], ...] = ()
    rpy: tuple[tuple[float, ...], ...] = ()
    path: str = ""
    sha256: str = ""
    time_scale: float = 1.0
    smoothing: float | str | None = None

    def __post_init__(self) -> None:
        if self.kind not in MOTION_KINDS:
            raise ConfigError(
                f"motion kind must be one of {', '.join(MOTION_KINDS)}, got {self.kind!r}"
            )
        scale = _number("time_scale", self.time_scale, "1")
        if not scale > 0.0:
            raise ConfigError(f"motion time_scale must be positive, got {self.time_scale!r}")
        object.__setattr__(self, "time_scale", scale)
        self._check_smoothing()
        for name in ("t", "q", "points", "rpy", "path", "sha256", "time_scale", "smoothing"):
            given = getattr(self, name) != MotionSpec.__dataclass_fields__[name].default
            if given and name not in _KEYS[self.kind]:
                raise ConfigError(
                    f"motion {name} does not go with kind = {self.kind!r}; it takes "
                    f"{', '.join(_KEYS[self.kind]) or 'no other key'}"
                )
            if not given and name in _REQUIRED[self.kind]:
                raise ConfigError(f"motion kind = {self.kind!r} needs {name}")
        if self.kind in ("waypoints", "cartesian"):
            self._check_points()
        if self.kind == "file":
            self._check_file()

    def _check_smoothing(self) -> None:
        value = self.smoothing
        if value is None or value == "gcv":
            return
        if isinstance(value, str):
            raise ConfigError(f'motion smoothing must be a number [s³] or "gcv", got {value!r}')
        lam = _number("smoothing", value, "s³")
        if lam < 0.0:
            raise ConfigError(f"motion smoothing must be >= 0 [s³], got {value!r}")
        object.__setattr__(self, "smoothing", lam if lam > 0.0 else None)

    def _check_points(self) -> None:
        if not isinstance(self.t, (list, tuple)):
            raise ConfigError(f"motion t must be a list of times [s], got {self.t!r}")
        t = tuple(_number(f"t[{i}]", x, "s") for i, x in enumerate(self.t))
        if not 2 <= len(t) <= MAX_WAYPOINTS:
            raise ConfigError(f"motion t must hold 2 to {MAX_WAYPOINTS} times, got {len(t)}")
        check_times("t", t)
        object.__setattr__(self, "t", t)
        names = ("q",) if self.kind == "waypoints" else ("points", "rpy")
        for name in names:
            value = getattr(self, name)
            if name == "rpy" and not value:
                continue
            unit, width = ("rad", None) if name == "q" else ("m" if name == "points" else "rad", 3)
            rows = _rows(name, value, unit, width)
            if len(rows) != len(t):
                raise ConfigError(f"motion {name} has {len(rows)} rows for {len(t)} times")
            object.__setattr__(self, name, rows)

    def _check_file(self) -> None:
        if not isinstance(self.path, str):
            raise ConfigError(f"motion path must be a string, got {self.path!r}")
        path = Path(self.path)
        if path.suffix.lower() not in MOTION_FILE_SUFFIXES:
            raise ConfigError(
                f"motion path {self.path}: a motion file is {', '.join(MOTION_FILE_SUFFIXES)}"
            )
        if not isinstance(self.sha256, str):
            raise ConfigError(f"motion sha256 must be a string, got {self.sha256!r}")
        path = path.resolve()
        object.__setattr__(self, "path", str(path))
        if not self.sha256:
            object.__setattr__(self, "sha256", file_sha256(path))

    @property
    def end_time(self) -> float | None:
        """Time of the last point [s] (waypoints, cartesian, times ``time_scale``); None: the
        sweep's ``t_move``, a file's last row (known once the file is read)."""
        return self.t[-1] * self.time_scale if self.t else None

    def as_dict(self) -> dict[str, Any]:
        """The ``[scenario.motion]`` keys that are set, JSON-able."""
        out: dict[str, Any] = {"kind": self.kind}
        for name in _KEYS[self.kind]:
            value = getattr(self, name)
            if value and not (name == "time_scale" and value == 1.0):
                out[name] = [list(v) for v in value] if name in ("q", "points", "rpy") else (
                    list(value) if isinstance(value, tuple) else value
                )  # fmt: skip
        return out

    def identity(self) -> dict[str, Any]:
        """:meth:`as_dict` without a file's path: what enters the scenario's hash (a file
        enters by its content)."""
        out = self.as_dict()
        out.pop("path", None)
        return out


#: The keys of a ``[scenario.motion]`` table.
MOTION_KEYS = ("kind", "t", "q", "points", "rpy", "path", "sha256", "time_scale", "smoothing")


def motion_from_table(table: Any, base: Path | None = None) -> MotionSpec:
    """A :class:`MotionSpec` from a ``[scenario.motion]`` table (or its JSON form).

    Args:
        table: The table, or a MotionSpec (returned as it is).
        base: The folder a relative ``path`` is relative to (the TOML file's); None: the
            working directory.
    """
    if isinstance(table, MotionSpec):
        return table
    if not isinstance(table, dict):
        raise ConfigError(f"motion must be a table ([scenario.motion]), got {table!r}")
    refuse_unknown_keys(table, MOTION_KEYS, "motion: unknown key(s)")
    values = dict(table)
    if base is not None and isinstance(values.get("path"), str) and values["path"]:
        values["path"] = str((base / values["path"]).resolve())
    return MotionSpec(**values)


__all__ = [
    "MAX_MOTION_FILE_BYTES",
    "MAX_WAYPOINTS",
    "MOTION_FILE_SUFFIXES",
    "MOTION_KEYS",
    "MOTION_KINDS",
    "MotionSpec",
    "check_times",
    "file_sha256",
    "motion_from_table",
]
