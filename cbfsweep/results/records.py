"""The records of the results database: a run as the store writes it, and the typed rows back;
where and with what a sweep ran (:class:`SweepProvenance`, in its ``sweeps`` row).

The columns of the ``runs`` table are the run's identity (run_id, scenario, solver, r_o, κ1, κ2),
its status and the :class:`~cbfsweep.core.metrics.Metrics` fields, in ``sql/schema.sql``'s order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..core.config import RunSpec
from ..core.metrics import DIVERGED_VELOCITY_RATIO, TRAJECTORY_COLUMNS, Metrics, RunResult
from ..exceptions import StoreError

STATUSES = ("good", "collided", "stalled", "diverged", "failed")

METRIC_COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(Metrics))

#: The metrics added by schema version 2 (whole-arm safety): after ``created_at`` in the
#: table and in exports, as ``ALTER TABLE`` adds them to a version-1 database.
ARM_METRIC_COLUMNS: tuple[str, ...] = METRIC_COLUMNS[METRIC_COLUMNS.index("wall_time_s") + 1 :]
RUN_COLUMNS: tuple[str, ...] = (
    "run_id",
    "sweep_id",
    "scenario_hash",
    "solver",
    "r_o",
    "k1",
    "k2",
    "status",
    "error",
    *(c for c in METRIC_COLUMNS if c not in ARM_METRIC_COLUMNS),
    "created_at",
    *ARM_METRIC_COLUMNS,
)

_BOOL_COLUMNS = tuple(f.name for f in fields(Metrics) if f.type in ("bool", bool))

_INT_COLUMNS = tuple(f.name for f in fields(Metrics) if f.type in ("int", int))

_FLOAT_COLUMNS = (
    "r_o",
    "k1",
    "k2",
    *(f.name for f in fields(Metrics) if f.type in ("float", float)),
)


@dataclass(frozen=True)
class SweepProvenance:
    """Where and with what a sweep ran: the ``backend``, ``jobs``, ``packages_json``,
    ``git_revision`` and ``machine`` columns of its ``sweeps`` row.

    Attributes:
        backend: ``loky`` or ``dask``.
        jobs: Worker processes (loky) or concurrent tasks (dask), as resolved.
        packages: Package name → version.
        git_revision: The checkout's revision (``+dirty`` when modified), or None.
        machine: Hostname, platform, machine and CPU count.
    """

    backend: str = "loky"
    jobs: int = 1
    packages: Mapping[str, str] = field(default_factory=dict)
    git_revision: str | None = None
    machine: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RunRecord:
    """One finished run as the store writes it: the runs row and its trajectory.

    Attributes:
        run_id: Content-derived id (:func:`cbfsweep.core.config.run_id`).
        scenario_hash: :func:`cbfsweep.core.config.scenario_hash` of its scenario.
        solver: The resolved QP path.
        spec: r_o, κ1, κ2.
        status: One of :data:`STATUSES`.
        error: Why the run failed or diverged, else None.
        metrics: The metrics, None when the run raised (status ``failed``).
        trajectory: Samples, shape (n_log, len(columns)), or None.
        columns: Names of the trajectory's columns (the robot's
            :func:`~cbfsweep.core.metrics.trajectory_columns`); default those of a 6-joint arm.
    """

    run_id: str
    scenario_hash: str
    solver: str
    spec: RunSpec
    status: str
    error: str | None
    metrics: Metrics | None
    trajectory: npt.NDArray[np.float64] | None
    columns: tuple[str, ...] = TRAJECTORY_COLUMNS

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise StoreError(f"status must be one of {', '.join(STATUSES)}, got {self.status!r}")
        if self.status != "failed" and (self.metrics is None or self.trajectory is None):
            raise StoreError(
                f"run {self.run_id}: status {self.status} needs metrics and a trajectory"
            )

    @classmethod
    def from_result(cls, result: RunResult, scenario_hash: str) -> RunRecord:
        """The record of a run that finished (status = its outcome, possibly ``diverged``)."""
        m = result.metrics
        error = None
        if m.outcome == "diverged" and not m.finite:
            error = f"the state became non-finite after {m.steps} steps"
        elif m.outcome == "diverged":
            error = (
                f"the joints reached {m.max_velocity_ratio:.3g} times their velocity limits "
                f"(diverged past {DIVERGED_VELOCITY_RATIO:g})"
            )
        return cls(
            result.run_id,
            scenario_hash,
            result.solver,
            result.spec,
            m.outcome,
            error,
            m,
            result.trajectory,
            result.columns,
        )

    @classmethod
    def failed(
        cls, run_id: str, scenario_hash: str, solver: str, spec: RunSpec, error: str
    ) -> RunRecord:
        """The record of a run that raised: no metrics, no trajectory."""
        return cls(run_id, scenario_hash, solver, spec, "failed", error, None, None)

    def as_row(self, sweep_id: int, created_at: str) -> dict[str, Any]:
        """The ``runs`` row (booleans as 0/1; NaN becomes NULL in SQLite)."""
        row: dict[str, Any] = {
            "run_id": self.run_id,
            "sweep_id": sweep_id,
            "scenario_hash": self.scenario_hash,
            "solver": self.solver,
            "r_o": self.spec.r_o,
            "k1": self.spec.k1,
            "k2": self.spec.k2,
            "status": self.status,
            "error": self.error,
        }
        metrics = self.metrics.as_dict() if self.metrics is not None else {}
        for name in METRIC_COLUMNS:
            value = metrics.get(name)
            if isinstance(value, bool):
                value = int(value)
            row[name] = value
        if self.metrics is None:
            row["good_run"] = 0
        row["created_at"] = created_at
        return row


def python_row(row: dict[str, Any]) -> dict[str, Any]:
    """A runs row with flags as bool (None when NULL) and NULL floats as NaN."""
    out = dict(row)
    for name in _BOOL_COLUMNS:
        if out.get(name) is not None:
            out[name] = bool(out[name])
    for name in _FLOAT_COLUMNS:
        if out.get(name) is None:
            out[name] = math.nan
    return out


def typed_frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    frame = pd.DataFrame(rows, columns=list(RUN_COLUMNS))
    for name in _FLOAT_COLUMNS:
        frame[name] = pd.to_numeric(frame[name], errors="coerce").astype("float64")
    for name in _BOOL_COLUMNS:
        frame[name] = frame[name].astype("boolean")
    frame["good_run"] = frame["good_run"].fillna(False).astype(bool)
    for name in (*_INT_COLUMNS, "sweep_id"):
        frame[name] = frame[name].astype("Int64")
    return frame


__all__ = [
    "ARM_METRIC_COLUMNS",
    "METRIC_COLUMNS",
    "RUN_COLUMNS",
    "STATUSES",
    "RunRecord",
    "SweepProvenance",
    "python_row",
    "typed_frame",
]
