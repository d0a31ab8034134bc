"""The ``sweeps`` row of a call: what it is asked to record (:class:`NewSweep`) and the
provenance it records (package versions, git revision, machine; :func:`start_sweep`).
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.cbf import resolve_solver
from ..core.config import Scenario
from ..results.records import SweepProvenance
from ..results.store import Store
from .plan import RunPlan

#: Packages whose versions each sweep records.
RECORDED_PACKAGES = (
    "cbfsweep",
    "pin",
    "numpy",
    "scipy",
    "qpsolvers",
    "clarabel",
    "daqp",
    "pandas",
    "pyarrow",
    "joblib",
    "dask",
    "distributed",
)


def provenance() -> tuple[dict[str, str], str | None, dict[str, Any]]:
    """(package versions, git revision or None, machine) recorded with every sweep."""
    packages = {"python": platform.python_version()}
    for name in RECORDED_PACKAGES:
        try:
            packages[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    machine = {
        "hostname": platform.node(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }
    return packages, _git_revision(), machine


def _git_revision() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}+dirty" if dirty else head or None


def start_sweep(
    store: Store,
    *,
    name: str,
    grid_json: str,
    scenario: Scenario,
    solver: str,
    n_runs: int,
    backend: str = "loky",
    jobs: int = 1,
) -> int:
    """A ``sweeps`` row with this process's provenance (or the unfinished one to resume)."""
    packages, git_revision, machine = provenance()
    return store.begin_sweep(
        grid_name=name,
        grid_json=grid_json,
        scenario=scenario,
        solver=resolve_solver(solver, effort_limits=scenario.torque_limits),
        n_runs=n_runs,
        provenance=SweepProvenance(backend, jobs, packages, git_revision, machine),
    )


@dataclass(frozen=True)
class NewSweep:
    """The ``sweeps`` row :func:`~cbfsweep.pipeline.sweep.execute` records (or resumes) for its
    runs.

    Attributes:
        name: Grid name of the sweep.
        grid_json: What the sweep ran (None: the name and the plan's distinct specs).
        reuse_finished: When every run is stored and a finished sweep of the same grid_json,
            scenario and solver exists, write nothing and report that sweep (nothing to do).
    """

    name: str
    grid_json: str | None = None
    reuse_finished: bool = False

    def json_of(self, plan: RunPlan) -> str:
        if self.grid_json is not None:
            return self.grid_json
        return json.dumps(
            {"name": self.name, "specs": [[s.r_o, s.k1, s.k2] for s in plan.unique.values()]},
            separators=(",", ":"),
        )
