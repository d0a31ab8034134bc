"""What a stored run counts as: a good run (and a safe one, under a collision check and a
clearance margin), a grid run, and the counts of each outcome.

The rules here are the ones every reader of a results database applies (the scores, the
ranking, the searches, the oracle); ``sql/queries/ranked_runs.sql`` states the good run and the
grid run in SQL too (``tests/test_ranking.py`` holds the twins equal).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np
import pandas as pd

from ..exceptions import ConfigError

logger = logging.getLogger(__name__)

#: A sweep whose grid name starts with this was recorded by a search (``search:<strategy>``).
SEARCH_SWEEP_PREFIX = "search:"
#: A sweep whose grid name starts with this holds held-out validation runs
#: (``validate:<model>``); they never enter a training table.
HELD_OUT_SWEEP_PREFIX = "validate:"
#: A sweep whose grid name starts with this holds the runs of sampled plants
#: (``sample:<grid>``, ``cbfsweep run --samples``); they are samples of the robust score
#: (:mod:`cbfsweep.results.robust`), never grid runs of a training table.
SAMPLE_SWEEP_PREFIX = "sample:"

#: Which collision makes a run not good: the end-effector sphere's (the paper's), any body
#: sphere's (``collided_arm``), or the URDF collision meshes' (``min_clearance_mesh`` < 0).
SAFETIES = ("ee", "arm", "mesh")


def check_safety(safety: str) -> str:
    """``safety`` if it is one of :data:`SAFETIES`; else a :class:`ConfigError` naming them."""
    if safety not in SAFETIES:
        raise ConfigError(f"safety must be one of {', '.join(SAFETIES)}, got {safety!r}")
    return safety


def safe_mask(runs: pd.DataFrame, safety: str = "ee") -> pd.Series:
    """Which runs pass the collision check of ``safety`` (on top of :func:`good_mask`).

    ``ee``: every run (``good_run`` already holds the end effector's); ``arm``: no body sphere
    collided; ``mesh``: the protected meshes stayed out of every obstacle at every sample.

    Raises:
        ConfigError: ``mesh`` or ``arm`` for runs that lack the metric (stored by a version
            before the whole-arm metrics, or a robot without a builtin sphere model).
    """
    check_safety(safety)
    if safety == "ee":
        return pd.Series(True, index=runs.index)
    column = "collided_arm" if safety == "arm" else "min_clearance_mesh"
    values = runs[column] if column in runs.columns else pd.Series(np.nan, index=runs.index)
    measured = runs["status"].isin(("good", "collided", "stalled"))
    missing = int((measured & values.isna()).sum())
    if missing:
        raise ConfigError(
            f"{{safety}} {safety} needs {column}, which {missing} runs lack (stored before the "
            "whole-arm metrics, or a robot without a builtin sphere model); rerun them or use "
            "{safety} ee",
            field="safety",
            value=safety,
        )
    if safety == "arm":
        return ~values.astype("boolean").fillna(True).astype(bool)
    return pd.to_numeric(values, errors="coerce").fillna(-1.0) >= 0.0


def clearance(runs: pd.DataFrame, safety: str = "ee") -> pd.Series:
    """Each run's minimum clearance [m] under ``safety``: the end-effector sphere's
    (``min_clearance``), the least of it and every body sphere's (``arm``), or the meshes'
    (``mesh``); NaN where a run has no such metric (a failed run)."""
    check_safety(safety)
    ee = pd.to_numeric(runs["min_clearance"], errors="coerce").astype(float)
    if safety == "ee":
        return ee
    if safety == "arm":
        arm = runs["min_clearance_arm"] if "min_clearance_arm" in runs.columns else ee
        return pd.Series(np.fmin(ee, pd.to_numeric(arm, errors="coerce")), index=runs.index)
    mesh = runs["min_clearance_mesh"] if "min_clearance_mesh" in runs.columns else np.nan
    return pd.to_numeric(pd.Series(mesh, index=runs.index), errors="coerce").astype(float)


def check_margin(margin: float) -> float:
    """``margin`` [m] if it is a finite number >= 0; else a :class:`ConfigError`."""
    if isinstance(margin, bool) or not isinstance(margin, int | float):
        raise ConfigError(f"{{margin}} must be a number [m], got {margin!r}", field="margin")
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ConfigError(
            f"{{margin}} must be finite and >= 0 [m], got {margin!r}", field="margin", value=margin
        )
    return float(margin)


def good_mask(runs: pd.DataFrame) -> pd.Series:
    """Which stored runs are good runs: status ``good`` and ``good_run`` true (NULL: false).

    The rule for a stored run everywhere (scores, ranking, search, oracle); its SQL twin is the
    ``good_run`` column of ``sql/queries/ranked_runs.sql``. For a run that has metrics it
    equals the simulator's own :attr:`cbfsweep.core.simulate.Metrics.good_run`.
    """
    good_run = runs["good_run"].astype("boolean").fillna(False).astype(bool)
    return (runs["status"] == "good") & good_run


def is_grid_sweep(grid_name: str) -> bool:
    """Whether a sweep named ``grid_name`` is a grid sweep (``cbfsweep run``).

    Sweeps a search recorded (:data:`SEARCH_SWEEP_PREFIX`), held-out validation sweeps
    (:data:`HELD_OUT_SWEEP_PREFIX`) and the sweeps of sampled plants
    (:data:`SAMPLE_SWEEP_PREFIX`) are not. A *grid run* is a run that at least one grid
    sweep holds (``sweep_runs``); the ``grid_run`` column of ``sql/queries/ranked_runs.sql``
    is the SQL twin of :func:`grid_run_ids`.
    """
    name = str(grid_name)
    prefixes = (SEARCH_SWEEP_PREFIX, HELD_OUT_SWEEP_PREFIX, SAMPLE_SWEEP_PREFIX)
    return not name.startswith(prefixes)


def grid_run_ids(store: GridStore) -> frozenset[str]:
    """The run ids of every grid run of ``store`` (see :func:`is_grid_sweep`)."""
    sweeps = store.sweeps_frame()
    ids: set[str] = set()
    for sweep_id, name in zip(sweeps["id"], sweeps["grid_name"], strict=True):
        if is_grid_sweep(name):
            ids.update(map(str, store.runs_frame(sweep_id=int(sweep_id))["run_id"]))
    return frozenset(ids)


class ResultsStore(Protocol):
    """What scoring needs of a results database (``cbfsweep.results.store.Store`` provides it)."""

    def query(self, name: str, params: Mapping[str, Any] | None = None) -> pd.DataFrame: ...


class GridStore(Protocol):
    """What :func:`grid_run_ids` needs of a results database."""

    def sweeps_frame(self) -> pd.DataFrame: ...

    def runs_frame(self, *, sweep_id: int | None = None) -> pd.DataFrame: ...


def outcome_counts(store: ResultsStore) -> pd.DataFrame:
    """Per scenario and r_o: runs, good, collided, stalled, diverged, failed."""
    return store.query("outcome_counts", {})
