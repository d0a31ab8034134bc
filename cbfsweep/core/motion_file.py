"""A motion file: CSV or Parquet of ``t, q_1..q_n`` and optionally ``v_1..v_n, a_1..a_n``.

Times [s] start at 0 and increase strictly; q [rad], v [rad/s], a [rad/s²]; n is the robot's
joint count. The file is read when a simulator builds the motion and must still have the
SHA-256 the scenario recorded. Without v and a they come from a spline through the rows' q,
per joint:

- by default the interpolating quintic spline (scipy's ``make_interp_spline``, k = 5) with zero
  velocity and acceleration at both ends: it passes through every q, is continuous to the
  fourth derivative, and reproduces any quintic polynomial exactly;
- with ``smoothing = λ`` [s³] the cubic smoothing spline (scipy's ``make_smoothing_spline``),
  the f minimising Σᵢ (qᵢ − f(tᵢ))² + λ ∫ f''(t)² dt, natural (f'' = 0 at both ends); with
  ``smoothing = "gcv"`` λ is chosen by generalised cross-validation. Its q, v and a at the
  rows replace the file's q (the start pose is f(0)). For a noisy recording.

Both are fitted on the file's own times; ``time_scale`` s then divides v by s and a by s².
The rows are joined by
:class:`~cbfsweep.core.knot_path.KnotPath` (exact q, v, a at every row).
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.interpolate import make_interp_spline, make_smoothing_spline

from ..exceptions import ConfigError
from .knot_path import KnotPath
from .motion_spec import MAX_MOTION_FILE_BYTES, MotionSpec, check_times
from .robot import Robot

Array = npt.NDArray[np.float64]


def _read(spec: MotionSpec) -> pd.DataFrame:
    """The file's table, after its size and SHA-256 are checked."""
    path = Path(spec.path)
    try:
        if not path.is_file():
            what = "not a regular file" if path.exists() else "no such file"
            raise ConfigError(f"motion file {path}: {what}")
        if path.stat().st_size > MAX_MOTION_FILE_BYTES:
            raise ConfigError(f"motion file {path}: more than {MAX_MOTION_FILE_BYTES} bytes")
        content = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"motion file {path}: cannot read: {exc}") from None
    digest = hashlib.sha256(content).hexdigest()
    if digest != spec.sha256:
        raise ConfigError(
            f"motion file {path} changed since its scenario was read: SHA-256 {digest[:16]}…, "
            f"the scenario's {spec.sha256[:16]}…"
        )
    try:
        if path.suffix.lower() == ".csv":
            return pd.read_csv(io.BytesIO(content), skipinitialspace=True)
        return pd.read_parquet(io.BytesIO(content))
    except Exception as exc:  # pandas and pyarrow raise many types for a malformed file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"motion file {path}: cannot parse: {first}") from None


def _columns(path: str, table: pd.DataFrame, nq: int) -> bool:
    """Check the header: t, q_1..q_n with n = ``nq`` (the robot's), then v_i and a_i or none;
    return whether v and a are given."""
    names = [str(c).strip() for c in table.columns]
    q_names = [c for c in names if c.startswith("q_")]
    if len(q_names) != nq:
        raise ConfigError(
            f"motion file {path}: {len(q_names)} joint columns (q_1..q_n); the robot has {nq}"
        )
    expected = ["t", *(f"q_{i}" for i in range(1, nq + 1))]
    full = expected + [f"{x}_{i}" for x in "va" for i in range(1, nq + 1)]
    if names not in (expected, full):
        raise ConfigError(
            f"motion file {path}: columns {', '.join(names)}; expected t, q_1..q_{nq} "
            f"(and v_1..v_{nq}, a_1..a_{nq})"
        )
    return names == full


def _values(path: str, table: pd.DataFrame) -> Array:
    try:
        values = table.to_numpy(dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"motion file {path}: every value must be a number") from None
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        i, j = bad[0]
        raise ConfigError(
            f"motion file {path}: row {i + 1}, column {table.columns[j]} is not a finite number"
        )
    return values


def file_path(spec: MotionSpec, robot: Robot) -> KnotPath:
    """The knots of a file motion (the module docstring) for ``robot``.

    Raises:
        ConfigError: A missing, changed or malformed file; fewer than 2 rows; another
            joint count than the robot's; times that do not start at 0 or do not increase.
    """
    table = _read(spec)
    nq = robot.model.nq
    given = _columns(spec.path, table, nq)
    values = _values(spec.path, table)
    if len(values) < 2:
        raise ConfigError(f"motion file {spec.path}: {len(values)} rows; a motion needs 2")
    t = values[:, 0]
    try:
        check_times("t", list(t))
    except ConfigError as exc:
        raise ConfigError(f"motion file {spec.path}: {exc}") from None
    q = values[:, 1 : 1 + nq].copy()
    if given:
        if spec.smoothing is not None:
            raise ConfigError(
                f"motion file {spec.path} gives v and a; smoothing is for a file of t and q only"
            )
        v, a = values[:, 1 + nq : 1 + 2 * nq], values[:, 1 + 2 * nq :]
    elif spec.smoothing is None:
        rest = [(1, np.zeros(nq)), (2, np.zeros(nq))]
        spline = make_interp_spline(t, q, k=5, bc_type=(rest, rest), axis=0)
        v, a = spline.derivative(1)(t), spline.derivative(2)(t)
    else:
        q, v, a = _smoothed(t, q, spec.smoothing)
    s = spec.time_scale
    return KnotPath(t * s, q, np.asarray(v, dtype=float) / s, np.asarray(a, dtype=float) / (s * s))


def _smoothed(t: Array, q: Array, smoothing: float | str) -> tuple[Array, Array, Array]:
    """q, v, a at the times ``t`` (K,) [s] of the cubic smoothing spline of each joint's
    ``q`` (K, n) [rad], λ = ``smoothing`` [s³] or by generalised cross-validation (``"gcv"``)."""
    lam = None if smoothing == "gcv" else float(smoothing)
    out = np.empty((3, *q.shape))
    for j in range(q.shape[1]):
        spline = make_smoothing_spline(t, q[:, j], lam=lam)
        out[0, :, j] = spline(t)
        out[1, :, j] = spline.derivative(1)(t)
        out[2, :, j] = spline.derivative(2)(t)
    return out[0], out[1], out[2]


__all__ = ["file_path"]
