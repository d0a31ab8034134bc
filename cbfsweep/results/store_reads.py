"""The reads of a results database: its runs and sweeps as frames, a run's trajectory checked
against its stored checksum, a stored scenario, the sampled plants, and the exports.

Part of :class:`~cbfsweep.results.store.Store` (``docs/results.md``): every method here is a
``Store`` method.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from ..core.config import Scenario, scenario_from_dict
from ..exceptions import StoreError
from .database import expected_schema_version, sqlite_errors
from .features import feature_frame, with_features
from .files import write_frame
from .json_files import check_shape, parse_json
from .records import STATUSES, python_row, typed_frame
from .store_base import StoreBase, chunks, sql_text
from .trajectories import folder_listing, read_trajectory, trajectory_path, trajectory_problem
from .write_lock import lock_path

logger = logging.getLogger(__name__)

RERUN_HINT = (
    "rerun `cbfsweep run` with the same grid (or the search that made it) to re-simulate it"
)


class StoreReads(StoreBase):
    """Every read of :class:`~cbfsweep.results.store.Store` (and its exports to files)."""

    def runs_frame(
        self, r_o: float | None = None, status: str | None = None, sweep_id: int | None = None
    ) -> pd.DataFrame:
        """Every column of the runs (optionally of one r_o [m], status, or sweep), then the
        feature columns of a scenario family (float, NaN for a scenario without them;
        none when the database holds no family).

        Dtypes: the metric flags are pandas ``boolean`` (NA for failed runs) except
        ``good_run`` (bool), ``qp_failures``/``steps``/``sweep_id`` ``Int64``, other numbers
        float64 (NaN where NULL).
        """
        if status is not None and status not in STATUSES:
            raise StoreError(f"status must be one of {', '.join(STATUSES)}, got {status!r}")
        if r_o is not None and (
            isinstance(r_o, bool) or not isinstance(r_o, int | float) or not math.isfinite(r_o)
        ):  # SQLite binds NaN as NULL, which the query reads as "no filter": every run
            raise StoreError(f"the r_o filter must be a finite number [m], got {r_o!r}")
        rows = self._fetch("runs", {"r_o": r_o, "status": status, "sweep_id": sweep_id})
        return with_features(typed_frame(rows), self.feature_frame())

    def feature_frame(self) -> pd.DataFrame:
        """The feature values of the family scenarios, by scenario_hash
        (:func:`cbfsweep.results.features.feature_frame`; empty without a family)."""
        return feature_frame(self)

    def runs_by_id(self, ids: Iterable[str]) -> dict[str, dict[str, Any]]:
        """The runs rows of ``ids`` that exist, by run_id (Python values; NULL floats as NaN)."""
        out: dict[str, dict[str, Any]] = {}
        for chunk in chunks(list(ids)):
            for row in self._fetch("runs_by_id", {"ids": json.dumps(chunk)}):
                out[row["run_id"]] = python_row(row)
        return out

    def existing_run_ids(self, ids: Iterable[str], *, include_failed: bool = True) -> set[str]:
        """The subset of ``ids`` stored with what they need: what a sweep need not simulate.

        A run that did not fail counts only if its trajectory file is there and holds that
        run (its Parquet metadata ``run_id``; the footer alone is read): a run whose file is
        missing or another run's is left out, so the sweep simulates it again and
        :meth:`write_results` replaces it. Runs of status ``failed`` (no file) count unless
        ``include_failed`` is False.
        """
        stored = self._stored_statuses(ids)
        present = self._trajectory_names() if stored else set()
        digests = self._checksums(stored)
        found: set[str] = set()
        for run_id, status in stored.items():
            if status == "failed":
                if include_failed:
                    found.add(run_id)
                continue
            problem = self.trajectory_problem(run_id, present, digests)
            if problem is None:
                found.add(run_id)
            else:
                logger.warning("run %s: %s; it is simulated again", run_id, problem)
        return found

    def _stored_statuses(self, ids: Iterable[str]) -> dict[str, str]:
        """Status by run_id of the stored runs among ``ids``."""
        sql = sql_text("run_statuses")
        found: dict[str, str] = {}
        with sqlite_errors(f"{self.path}: reading the stored run ids failed"):
            for chunk in chunks(list(ids)):
                found.update(self.connection.execute(sql, (json.dumps(chunk),)).fetchall())
        return found

    def _trajectory_names(self) -> set[str]:
        """The names in the trajectory folder (one directory listing instead of a stat each)."""
        return folder_listing(self.trajectory_dir)

    def trajectory_problem(
        self,
        run_id: str,
        names: set[str] | None = None,
        checksums: Mapping[str, str] | None = None,
    ) -> str | None:
        """What is wrong with the trajectory file of a stored run, or None when it is its own
        (:func:`cbfsweep.results.trajectories.trajectory_problem`): its bytes against the
        SHA-256 stored with it (``checksums``, by run_id, read here when None), or for a run
        stored without one, the run id in its footer."""
        if checksums is None:
            checksums = self._checksums([run_id])
        return trajectory_problem(
            self.trajectory_path(run_id), run_id, names, checksums.get(run_id)
        )

    def _checksums(self, ids: Iterable[str]) -> dict[str, str]:
        """The stored SHA-256 of the trajectory files of ``ids`` (those that have one; none in a
        database of schema version 3 or older, read as it is)."""
        if self.schema_version != expected_schema_version():
            return {}
        sql = sql_text("trajectory_checksums")
        found: dict[str, str] = {}
        with sqlite_errors(f"{self.path}: reading the trajectory checksums failed"):
            for chunk in chunks(list(ids)):
                found.update(self.connection.execute(sql, (json.dumps(chunk),)).fetchall())
        return found

    def trajectory_path(self, run_id: str) -> Path:
        """Where the trajectory of ``run_id`` is (or would be) stored."""
        return trajectory_path(self.trajectory_dir, run_id)

    def trajectory(self, run_id: str) -> pd.DataFrame:
        """The stored trajectory of a run: its robot's columns
        (:func:`cbfsweep.core.metrics.trajectory_columns`), float64, SI units."""
        rows = self.runs_by_id([run_id])
        if run_id not in rows:
            raise StoreError(f"{self.path}: no run with id {run_id!r}")
        if rows[run_id]["status"] == "failed":
            raise StoreError(f"run {run_id} failed ({rows[run_id]['error']}) and has no trajectory")
        problem = self.trajectory_problem(run_id)
        if problem is not None:
            raise StoreError(f"{self.path}: run {run_id}: {problem}; {RERUN_HINT}")
        return read_trajectory(self.trajectory_path(run_id), run_id)

    def scenario(self, scenario_hash: str) -> Scenario:
        """The scenario stored under ``scenario_hash``."""
        with sqlite_errors(f"{self.path}: reading scenario {scenario_hash} failed"):
            row = self.connection.execute(sql_text("scenario_json"), (scenario_hash,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no scenario with hash {scenario_hash!r}")
        source = f"{self.path}: scenario {scenario_hash}"
        values = check_shape(
            parse_json(row[0], source=source, error=StoreError),
            {"*": "any"},
            source=source,
            error=StoreError,
        )
        # as written: a field left out is the class default, not a robot's (older versions)
        return scenario_from_dict(values, source=f"scenario {scenario_hash}", robot_defaults=False)

    def export_runs(
        self,
        out: Path | str,
        r_o: float | None = None,
        status: str | None = None,
        sweep_id: int | None = None,
    ) -> int:
        """Write the runs (as :meth:`runs_frame`) to ``out`` (.parquet or .csv); the count.

        In a database with a sampled sweep, two more columns: ``sample`` (the run's sample
        index, NA for a nominal run) and ``plant`` (its sampled ``[scenario.plant]`` as JSON).
        """
        self._refuse_own_file(out)
        frame = self.runs_frame(r_o=r_o, status=status, sweep_id=sweep_id)
        frame = self.with_samples(frame)
        if "plant" in frame:  # a file's column holds the plant as JSON
            frame["plant"] = [
                None if p is None else json.dumps(p, sort_keys=True) for p in frame["plant"]
            ]
        write_frame(frame, out)
        return len(frame)

    def export_trajectory(self, run_id: str, out: Path | str) -> int:
        """Write one run's trajectory to ``out`` (.parquet or .csv); the number of samples."""
        self._refuse_own_file(out)
        frame = self.trajectory(run_id)
        write_frame(frame, out)
        return len(frame)

    def _refuse_own_file(self, out: Path | str) -> None:
        """Refuse an export onto a file of this database: the SQLite file, a file SQLite or
        cbfsweep keeps beside it, or anything in its trajectory folder (links resolved)."""
        target = Path(out).resolve()
        database = self.path.resolve()
        own = {database, lock_path(database)} | {
            Path(f"{database}{suffix}") for suffix in ("-wal", "-shm", "-journal")
        }
        folder = self.trajectory_dir.resolve()
        if target in own or target == folder or folder in target.parents:
            what = "a file of the database" if target in own else "in the trajectory folder of"
            raise StoreError(
                f"{out}: is {what} {self.path}; an export must not overwrite stored results, "
                "write it elsewhere"
            )

    def sweeps_frame(self) -> pd.DataFrame:
        """Every sweep with its number of stored runs, newest first (``sweeps`` query)."""
        return self.query("sweeps")

    def sample_frame(self) -> pd.DataFrame:
        """Every sampled plant's scenario: ``scenario_hash``, ``nominal_hash``, ``seed``,
        ``sample`` and ``plant`` (the sampled ``[scenario.plant]`` values, a dict); no rows
        when the database holds no sampled sweep."""
        frame = self.query("plant_samples", {})
        plants = [json.loads(text).get("plant", {}) for text in frame.get("scenario_json", [])]
        return frame.drop(columns=["scenario_json", "uncertainty_json"]).assign(plant=plants)

    def with_samples(self, runs: pd.DataFrame) -> pd.DataFrame:
        """``runs`` with each run's ``sample`` (its index, ``Int64``, NA for a run of no
        sampled plant) and ``plant`` (the sampled ``[scenario.plant]`` values, a dict, or
        None) when the database holds a sampled sweep; else ``runs`` itself."""
        samples = self.sample_frame()
        if samples.empty:
            return runs
        index = dict(zip(samples["scenario_hash"], samples["sample"], strict=True))
        plants = dict(zip(samples["scenario_hash"], samples["plant"], strict=True))
        keys = runs["scenario_hash"].astype(str)
        plant: list[Any] = [plants.get(k) for k in keys]
        return runs.assign(
            sample=pd.array([index.get(k) for k in keys], dtype="Int64"), plant=plant
        )

    def matching_sweep(
        self, grid_json: str, scenario_hash: str, solver: str
    ) -> tuple[int, str | None] | None:
        """(id, finished_at) of the newest sweep of this grid, scenario and solver, or None."""
        rows = self._fetch(
            "matching_sweep",
            {"grid_json": grid_json, "scenario_hash": scenario_hash, "solver": solver},
        )
        return (int(rows[0]["id"]), rows[0]["finished_at"]) if rows else None
