"""The writes of a results database: scenarios and their features, sweeps, a batch of runs with
their trajectory files, the scores, the sampled plants and their robust scores.

Part of :class:`~cbfsweep.results.store.Store` (``docs/results.md``): every method here is a
``Store`` method. A batch of runs is written in one transaction, after its trajectory files
are on disk (the invariants of :mod:`cbfsweep.results.store`).
"""

from __future__ import annotations

import functools
import json
import logging
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from ..core.config import Scenario, scenario_hash
from ..exceptions import StoreError
from .database import sqlite_errors
from .files import fsync_dir
from .records import RUN_COLUMNS, RunRecord, SweepProvenance
from .store_base import now_utc, sql_text
from .store_reads import StoreReads
from .trajectories import write_trajectory

logger = logging.getLogger(__name__)


@functools.cache
def _run_sql(name: str) -> str:
    """``upsert_run`` or ``replace_run`` with the columns of :data:`RUN_COLUMNS` filled in.

    A stored run is never changed, except a 'failed' one by a retry that did not fail
    (``upsert_run``), and one whose trajectory file was found missing or another run's by its
    re-simulation (``replace_run``).
    """
    return sql_text(name).format(
        columns=", ".join(RUN_COLUMNS),
        values=", ".join(":" + c for c in RUN_COLUMNS),
        updates=", ".join(f"{c} = excluded.{c}" for c in RUN_COLUMNS if c != "run_id"),
    )


class StoreWrites(StoreReads):
    """Every write of :class:`~cbfsweep.results.store.Store`."""

    def add_scenario(self, scenario: Scenario) -> str:
        """Store ``scenario`` if new; its hash."""
        key = scenario_hash(scenario)
        payload = json.dumps(scenario.as_dict(), sort_keys=True)
        self._write(sql_text("insert_scenario"), [(key, payload)])
        return key

    def add_features(self, scenario: Scenario, features: Mapping[str, float]) -> str:
        """Store ``scenario`` if new and its feature values (a family point); its hash.

        ``features`` maps a column name to its value, in column order (their positions).
        A value stored before for the same scenario and name is replaced (it is a field of the
        scenario, so it is the same value); storing the same values again changes nothing.
        """
        key = self.add_scenario(scenario)
        if features:
            self._write(
                sql_text("upsert_scenario_feature"),
                [(key, name, float(v), i) for i, (name, v) in enumerate(features.items())],
            )
        return key

    def add_sample(
        self, scenario: Scenario, nominal_hash: str, seed: int, index: int, uncertainty_json: str
    ) -> str:
        """Store ``scenario`` if new as sample ``index`` of ``seed`` drawn around the scenario
        ``nominal_hash`` (``plant_samples``); its hash. Storing it again changes nothing."""
        key = self.add_scenario(scenario)
        self._write(
            sql_text("insert_plant_sample"),
            [(key, nominal_hash, int(seed), int(index), uncertainty_json)],
        )
        return key

    def replace_robust_scores(self, rows: Sequence[Mapping[str, Any]]) -> int:
        """Replace every row of ``robust_scores`` by ``rows`` in one transaction; their number."""
        with self.writing("cannot write the robust_scores table"):
            self.connection.execute(sql_text("delete_robust_scores"))
            self.connection.executemany(sql_text("insert_robust_score"), rows)
        return len(rows)

    def begin_sweep(
        self,
        *,
        grid_name: str,
        grid_json: str,
        scenario: Scenario,
        solver: str,
        n_runs: int,
        provenance: SweepProvenance,
        resume: bool = True,
    ) -> int:
        """A new ``sweeps`` row, or (``resume``) the unfinished one of the same grid; its id.

        ``provenance``: where and with what the sweep runs (backend, jobs, packages, git
        revision, machine).

        Refused, before anything is written, where the trajectory folder cannot take a file
        (:meth:`check_trajectories_writable`): a sweep never simulates what it cannot store.
        """
        self.check_trajectories_writable()
        key = self.add_scenario(scenario)
        if resume:
            previous = self.matching_sweep(grid_json, key, solver)
            if previous is not None and previous[1] is None:
                logger.info("resuming sweep %d", previous[0])
                return previous[0]
        row = {
            "grid_name": grid_name,
            "grid_json": grid_json,
            "scenario_hash": key,
            "scenario_json": json.dumps(scenario.as_dict(), sort_keys=True),
            "solver": solver,
            "packages_json": json.dumps(dict(provenance.packages), sort_keys=True),
            "git_revision": provenance.git_revision,
            "machine": json.dumps(dict(provenance.machine), sort_keys=True),
            "backend": provenance.backend,
            "jobs": provenance.jobs,
            "n_runs": n_runs,
            "started_at": now_utc(),
        }
        sql = sql_text("insert_sweep").format(
            columns=", ".join(row), values=", ".join(":" + c for c in row)
        )
        self._write(sql, [row])
        with sqlite_errors(f"{self.path}: reading the new sweep's id failed"):
            (sweep_id,) = self.connection.execute(sql_text("last_sweep_id")).fetchone()
        return int(sweep_id)

    def check_trajectories_writable(self) -> None:
        """Refuse a trajectory folder that cannot take a file (a read-only folder or mount, a
        regular file in its place), creating the folder if missing; the probe is an anonymous
        temporary file, so nothing is left in it."""
        self._require_writable()
        folder = self.trajectory_dir
        if folder.exists() and not folder.is_dir():
            raise StoreError(
                f"{folder}: the trajectory folder of {self.path} is not a folder, so no run can "
                "be stored; move that file away and rerun"
            )
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=folder):
                pass
        except OSError as exc:
            raise StoreError(
                f"{folder}: cannot write the trajectories of {self.path} there "
                f"({exc.strerror or exc}), so no run can be stored; make it writable and rerun"
            ) from None

    def finish_sweep(self, sweep_id: int) -> None:
        """Mark a sweep finished (every run of it is stored)."""
        self._write(sql_text("finish_sweep"), [(now_utc(), sweep_id)])

    def link_runs(self, sweep_id: int, ids: Iterable[str]) -> None:
        """Record that the stored runs ``ids`` belong to sweep ``sweep_id`` too."""
        self._write(sql_text("link_run"), [(sweep_id, r) for r in ids])

    def replace_scores(self, rows_of: Callable[[], Sequence[Sequence[Any]]]) -> int:
        """Replace every row of ``scores`` by ``rows_of()``'s in one transaction; their number.

        ``rows_of`` runs inside the transaction (it reads the runs to score: a database of an
        older schema is upgraded first, and an error it raises leaves the file as it was). A
        row is (run_id, score, effort, normalise, scored_at, safety, margin).
        """
        with self.writing("cannot write the scores table"):
            rows = rows_of()
            self.connection.execute(sql_text("delete_scores"))
            self.connection.executemany(sql_text("insert_score"), rows)
        return len(rows)

    def write_results(self, batch: Sequence[RunRecord], sweep_id: int) -> int:
        """Store a batch of runs in one transaction; the number of rows added or replaced.

        Each trajectory is written to a temporary name, fsynced and renamed (and the folder
        fsynced) before the transaction that adds the rows commits. A run_id already stored is
        left as it is (its Parquet file is rewritten with identical content), except that a
        ``failed`` row is replaced by a run that did not fail (a retry), and so is a row whose
        trajectory file was missing or another run's (:meth:`trajectory_problem`, checked
        before anything is written). The SHA-256 of each file written is stored with its run
        in the same transaction (``trajectory_checksums``).
        """
        self._require_writable()
        if not batch:
            return 0
        started = time.perf_counter()
        stored = self._stored_statuses(r.run_id for r in batch)
        names = self._trajectory_names() if stored else set()
        digests = self._checksums(stored)
        damaged = {
            run_id
            for run_id, status in stored.items()
            if status != "failed" and self.trajectory_problem(run_id, names, digests) is not None
        }
        written = [r for r in batch if r.trajectory is not None]
        checksums: list[tuple[str, str]] = []
        if written:
            try:
                self.trajectory_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise StoreError(f"{self.trajectory_dir}: cannot create: {exc.strerror}") from None
            checksums = [(r.run_id, self._write_trajectory(r)) for r in written]
            fsync_dir(self.trajectory_dir)
        created_at = now_utc()
        rows = [r.as_row(sweep_id, created_at) for r in batch]
        kept = [row for row in rows if row["run_id"] not in damaged]
        replaced = [row for row in rows if row["run_id"] in damaged]
        with self.writing(f"{self.path}: writing {len(batch)} runs failed"):
            before = self.connection.total_changes
            self.connection.executemany(_run_sql("upsert_run"), kept)
            self.connection.executemany(_run_sql("replace_run"), replaced)
            new = self.connection.total_changes - before
            self.connection.executemany(sql_text("link_run"), [(sweep_id, r.run_id) for r in batch])
            # the files as now written, rewritten ones too
            self.connection.executemany(sql_text("upsert_trajectory_checksum"), checksums)
        logger.debug(
            "stored %d runs (%d new) in %.3f s", len(batch), new, time.perf_counter() - started
        )
        return new

    def _write_trajectory(self, record: RunRecord) -> str:
        return write_trajectory(self.trajectory_dir, record)
