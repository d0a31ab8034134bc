"""The results database: one SQLite file plus a folder of per-run Parquet trajectories.

``results/paper.sqlite`` holds the tables of ``sql/schema.sql`` (the single source of truth);
``results/paper.sqlite-trajectories/<run_id>.parquet`` holds each run's trajectory (a database
made before the folder was named in ``meta``: ``results/paper.parquet/``). :class:`Store` is the
one owner of the results: every query and every write goes through it. It is built from the
modules below it: :mod:`cbfsweep.results.database` (the SQLite file: schema, checks, transactions),
:mod:`cbfsweep.results.write_lock`, :mod:`cbfsweep.results.trajectories`,
:mod:`cbfsweep.results.records` and
:mod:`cbfsweep.results.files`. Layout, columns, units, writers, readers and resume semantics:
``docs/results.md``.

Invariants:
- a row in ``runs`` always has its trajectory file (except status ``failed``, which has
  none): the file is written under a temporary name, synced and renamed before the row's
  transaction commits; a file deleted, damaged or copied over later is detected (its bytes
  against the SHA-256 stored with its run; for a run stored before schema version 4, the run
  its Parquet metadata names), never served, and its run is simulated again by the next sweep;
- a run_id is stored at most once: runs are shared across sweeps; a stored row is replaced
  only by the retry of a ``failed`` run or the re-simulation of a run whose file was bad;
- a file that is missing, not SQLite, not a cbfsweep database, damaged or of another schema
  version is refused with :class:`StoreError` and never modified;
- one writer at a time (:class:`WriteLock`); readers take no lock.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import re
import sqlite3
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

from ..core.config import Scenario, scenario_from_dict, scenario_hash
from ..core.metrics import TRAJECTORY_COLUMNS, TRAJECTORY_UNITS
from ..exceptions import StoreError
from .database import (
    APPLICATION_ID,
    RESERVED_SUFFIXES,
    check_database,
    check_file,
    check_new_name,
    check_writable,
    connect_immutable,
    connect_read_only,
    create_database,
    expected_schema_version,
    migrate,
    query_sql,
    real_path,
    refusal,
    remove_stale_creations,
    schema_facts,
    sqlite_errors,
    sqlite_reason,
    sqlite_uri,
    transaction,
)
from .features import feature_frame, with_features
from .files import EXPORT_FORMATS, fsync_dir, remove_quietly, write_frame
from .json_files import check_shape, parse_json
from .older_schema import drop_views, show_current_schema
from .records import (
    METRIC_COLUMNS,
    RUN_COLUMNS,
    STATUSES,
    RunRecord,
    SweepProvenance,
    python_row,
    typed_frame,
)
from .trajectories import (
    TRAJECTORY_DIR_KEY,
    folder_listing,
    read_trajectory,
    remove_stale_temporaries,
    trajectory_folder,
    trajectory_path,
    trajectory_problem,
    write_trajectory,
)
from .write_lock import WriteLock, lock_path

logger = logging.getLogger(__name__)


@functools.cache
def _sql(name: str) -> str:
    """The text of the named query ``sql/queries/<name>.sql`` (read once per process)."""
    return query_sql(name)


@functools.cache
def _run_sql(name: str) -> str:
    """``upsert_run`` or ``replace_run`` with the columns of :data:`RUN_COLUMNS` filled in.

    A stored run is never changed, except a 'failed' one by a retry that did not fail
    (``upsert_run``), and one whose trajectory file was found missing or another run's by its
    re-simulation (``replace_run``).
    """
    return _sql(name).format(
        columns=", ".join(RUN_COLUMNS),
        values=", ".join(":" + c for c in RUN_COLUMNS),
        updates=", ".join(f"{c} = excluded.{c}" for c in RUN_COLUMNS if c != "run_id"),
    )


RERUN_HINT = (
    "rerun `cbfsweep run` with the same grid (or the search that made it) to re-simulate it"
)

_QUERY_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")

_CHUNK = 500


def now_utc() -> str:
    """The current time as ISO 8601 UTC, to the millisecond."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def trajectory_dir(db_path: Path | str) -> Path:
    """The Parquet folder of a database, as :attr:`Store.trajectory_dir` finds it.

    ``x/paper.sqlite`` -> ``x/paper.sqlite-trajectories`` for a database that names it in
    ``meta`` (every database made by this version) and for a path with no database yet;
    ``x/paper.parquet`` for one made by an earlier version (no ``meta`` row).
    """
    path = real_path(db_path)
    if path.is_file():
        try:
            with Store.open(path, read_only=True) as store:
                return store.trajectory_dir
        except StoreError:
            pass  # not a cbfsweep database: it has no folder; name the one it would get
    return trajectory_folder(path, schema_facts()[2])


class Store:
    """An open results database. Use :meth:`open` or :meth:`create_or_open`, then ``close``.

    A writable store holds the database's write lock (:class:`WriteLock`) until ``close``: one
    writer at a time, any number of readers (``read_only=True``, no lock).

    Args:
        path: The SQLite file.
        connection: Its connection (autocommit; batches use explicit transactions).
        meta: The ``meta`` rows (read from ``connection`` if None).
        read_only: Opened for reading only (writes are refused).
        lock: The write lock this store holds (None when read-only); released by ``close``.

    Attributes:
        trajectory_dir: The folder of the Parquet trajectories, as ``meta`` names it.
    """

    def __init__(
        self,
        path: Path,
        connection: sqlite3.Connection,
        *,
        meta: Mapping[str, str] | None = None,
        read_only: bool = False,
        lock: WriteLock | None = None,
    ) -> None:
        self.path = path
        self.connection = connection
        self.read_only = read_only
        self._lock = lock
        if meta is None:
            with sqlite_errors(f"{path}: reading meta failed"):
                meta = dict(connection.execute(_sql("meta")).fetchall())
        self.trajectory_dir = trajectory_folder(path, meta)
        self.schema_version = str(meta.get("schema_version"))
        #: TEMP views that give an older database the current tables' columns until the
        #: first write upgrades it (:mod:`.older_schema`).
        self._views: list[str] = []

    # -- opening ---------------------------------------------------------------------------

    @classmethod
    def open(cls, path: Path | str, *, read_only: bool = False) -> Store:
        """Open an existing cbfsweep database; refuse a missing, foreign or other-version file.

        Args:
            path: The SQLite file.
            read_only: Only read (``runs``, ``export``, ``report``, ...): takes no lock, works
                while another process writes, and on a read-only file, folder or mount.

        Raises:
            StoreError: The file is missing, not a cbfsweep database, damaged, of another
                schema version; or (writing) read-only, or being written by another process
                (the message names its pid).
        """
        path = real_path(path)
        check_file(path)
        if read_only:
            return cls._open_read_only(path)
        check_writable(path)
        lock = WriteLock.acquire(path)
        try:
            return cls._open_for_writing(path, lock)
        except BaseException:
            lock.release(refused=True)
            raise

    @classmethod
    def _open_for_writing(cls, path: Path, lock: WriteLock) -> Store:
        try:
            connection = sqlite3.connect(
                sqlite_uri(path, mode="rw"), uri=True, isolation_level=None, timeout=30.0
            )
        except sqlite3.Error as exc:
            raise StoreError(f"{path}: cannot open: {sqlite_reason(exc)}") from None
        try:
            meta = check_database(connection, path)  # an older schema: upgraded at 1st write
            with sqlite_errors(f"{path}: cannot open for writing"):
                connection.executescript(_sql("writer_settings"))
                # Reads before the first write see the current tables' columns, as a reader's.
                older = str(meta.get("schema_version")) != expected_schema_version()
                views = show_current_schema(connection) if older else []
            store = cls(path, connection, meta=meta, lock=lock)
            store._views = views
        except BaseException:
            connection.close()
            raise
        logger.debug("opened %s for writing", path)
        store._remove_stale_temporaries()
        return store

    @classmethod
    def _open_read_only(cls, path: Path) -> Store:
        """A query-only connection; on a read-only file or folder ``mode=ro``, and where SQLite
        cannot make the WAL index there (a read-only folder or mount) ``immutable=1``, which
        is exact as long as no ``-wal`` file holds changes.

        Where the file and folder are writable the connection is ``mode=rw`` with ``PRAGMA
        query_only``: it cannot write either, and its close removes the ``-wal``/``-shm``
        files as a writer's does (a ``mode=ro`` connection leaves them behind).
        """
        writable = os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)
        mode = "rw" if writable else "ro"
        connection = connect_read_only(path, sqlite_uri(path, mode=mode))
        try:
            connection.execute(_sql("query_only_on"))
            try:
                connection.execute(_sql("schema_probe")).fetchone()
            except sqlite3.Error as exc:  # a damaged file raises DatabaseError, not Operational
                if getattr(exc, "sqlite_errorname", "") != "SQLITE_CANTOPEN":
                    raise refusal(path, exc) from None
                connection.close()
                connection = connect_immutable(path)
            meta = check_database(connection, path)
            if str(meta.get("schema_version")) != expected_schema_version():
                # Read as it is: the current tables' columns over the older file, in memory.
                connection.execute(_sql("query_only_off"))
                show_current_schema(connection)
                connection.execute(_sql("query_only_on"))
            store = cls(path, connection, meta=meta, read_only=True)
        except BaseException:
            connection.close()
            raise
        logger.debug("opened %s read-only", path)
        return store

    @classmethod
    def create_or_open(cls, path: Path | str) -> Store:
        """Open ``path`` for writing, or create it (and its folder) with ``sql/schema.sql``.

        A new database is built under a temporary name and renamed, so a crash never leaves a
        half-initialised file behind. The write lock is taken first, so two processes never
        create or write the same database at once.
        """
        path = real_path(path)
        if path.exists():
            return cls.open(path)
        check_new_name(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"{path}: cannot create its folder: {exc.strerror}") from None
        check_writable(path)
        lock = WriteLock.acquire(path)
        created = False
        try:
            remove_stale_creations(path)
            if not path.exists():
                created = create_database(path)
            return cls._open_for_writing(path, lock)
        except BaseException:
            if created:  # its first open failed (a full disk): no database rather than one
                for name in (path, *(Path(f"{path}{s}") for s in ("-wal", "-shm", "-journal"))):
                    remove_quietly(name, quiet=True)
            lock.release(refused=True)
            raise

    def _remove_stale_temporaries(self) -> None:
        """Delete trajectory files half-written by a process that no longer runs."""
        remove_stale_temporaries(self.trajectory_dir)

    def close(self) -> None:
        """Close the connection (a WAL checkpoint folds the log into the file), then release
        the write lock."""
        try:
            with sqlite_errors(f"{self.path}: closing failed"):
                self.connection.close()
        finally:
            if self._lock is not None:
                self._lock.release()
                self._lock = None

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _require_writable(self) -> None:
        if self.read_only:
            raise StoreError(f"{self.path}: opened read-only; Store.open(path) to write")

    # -- reading ---------------------------------------------------------------------------

    def query(
        self, name_or_sql: str, params: Mapping[str, Any] | Sequence[Any] | None = None
    ) -> pd.DataFrame:
        """Run a named query (``sql/queries/<name>.sql``) or an SQL string; a DataFrame back."""
        sql = query_sql(name_or_sql) if _QUERY_NAME.fullmatch(name_or_sql) else name_or_sql
        try:
            return pd.read_sql_query(sql, self.connection, params=params)
        except (sqlite3.Error, pd.errors.DatabaseError) as exc:
            raise StoreError(f"{self.path}: query failed: {exc}") from None

    def _fetch(self, name: str, params: Mapping[str, Any]) -> list[dict[str, Any]]:
        sql = query_sql(name)
        with sqlite_errors(f"{self.path}: query {name} failed"):
            cursor = self.connection.execute(sql, params)
            rows = cursor.fetchall()
        names = [d[0] for d in cursor.description]
        return [dict(zip(names, row, strict=True)) for row in rows]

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
        for chunk in _chunks(list(ids)):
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
        sql = _sql("run_statuses")
        found: dict[str, str] = {}
        with sqlite_errors(f"{self.path}: reading the stored run ids failed"):
            for chunk in _chunks(list(ids)):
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
        sql = _sql("trajectory_checksums")
        found: dict[str, str] = {}
        with sqlite_errors(f"{self.path}: reading the trajectory checksums failed"):
            for chunk in _chunks(list(ids)):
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
            row = self.connection.execute(_sql("scenario_json"), (scenario_hash,)).fetchone()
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

    # -- writing ---------------------------------------------------------------------------

    @contextmanager
    def writing(self, failure: str) -> Iterator[None]:
        """One write transaction (:func:`cbfsweep.results.database.transaction`); in the first
        one of a database of an older schema version, its upgrade first (:func:`migrate`), so
        the upgrade commits with that write or not at all: a command refused before it
        writes (or inside this block) leaves the file as it was."""
        self._require_writable()
        old = self.schema_version
        try:
            with transaction(self.connection, failure):
                if old != expected_schema_version():
                    drop_views(self.connection, self._views)  # a rollback restores them
                    self.schema_version = migrate(self.connection, self.path, old)
                yield
        except BaseException:
            self.schema_version = old  # rolled back with the write
            raise
        if old != expected_schema_version():
            self._views = []

    def _write(self, sql: str, rows: Sequence[Mapping[str, Any]] | Sequence[Sequence[Any]]) -> int:
        """Run ``sql`` for each row in one transaction; the number of rows changed."""
        with self.writing(f"{self.path}: write failed"):
            before = self.connection.total_changes
            self.connection.executemany(sql, rows)
            return self.connection.total_changes - before

    def add_scenario(self, scenario: Scenario) -> str:
        """Store ``scenario`` if new; its hash."""
        key = scenario_hash(scenario)
        payload = json.dumps(scenario.as_dict(), sort_keys=True)
        self._write(_sql("insert_scenario"), [(key, payload)])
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
                _sql("upsert_scenario_feature"),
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
            _sql("insert_plant_sample"),
            [(key, nominal_hash, int(seed), int(index), uncertainty_json)],
        )
        return key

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

    def replace_robust_scores(self, rows: Sequence[Mapping[str, Any]]) -> int:
        """Replace every row of ``robust_scores`` by ``rows`` in one transaction; their number."""
        with self.writing("cannot write the robust_scores table"):
            self.connection.execute(_sql("delete_robust_scores"))
            self.connection.executemany(_sql("insert_robust_score"), rows)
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
        sql = _sql("insert_sweep").format(
            columns=", ".join(row), values=", ".join(":" + c for c in row)
        )
        self._write(sql, [row])
        with sqlite_errors(f"{self.path}: reading the new sweep's id failed"):
            (sweep_id,) = self.connection.execute(_sql("last_sweep_id")).fetchone()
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

    def matching_sweep(
        self, grid_json: str, scenario_hash: str, solver: str
    ) -> tuple[int, str | None] | None:
        """(id, finished_at) of the newest sweep of this grid, scenario and solver, or None."""
        rows = self._fetch(
            "matching_sweep",
            {"grid_json": grid_json, "scenario_hash": scenario_hash, "solver": solver},
        )
        return (int(rows[0]["id"]), rows[0]["finished_at"]) if rows else None

    def finish_sweep(self, sweep_id: int) -> None:
        """Mark a sweep finished (every run of it is stored)."""
        self._write(_sql("finish_sweep"), [(now_utc(), sweep_id)])

    def link_runs(self, sweep_id: int, ids: Iterable[str]) -> None:
        """Record that the stored runs ``ids`` belong to sweep ``sweep_id`` too."""
        self._write(_sql("link_run"), [(sweep_id, r) for r in ids])

    def replace_scores(self, rows_of: Callable[[], Sequence[Sequence[Any]]]) -> int:
        """Replace every row of ``scores`` by ``rows_of()``'s in one transaction; their number.

        ``rows_of`` runs inside the transaction (it reads the runs to score: a database of an
        older schema is upgraded first, and an error it raises leaves the file as it was). A
        row is (run_id, score, effort, normalise, scored_at, safety, margin).
        """
        with self.writing("cannot write the scores table"):
            rows = rows_of()
            self.connection.execute(_sql("delete_scores"))
            self.connection.executemany(_sql("insert_score"), rows)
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
            self.connection.executemany(_sql("link_run"), [(sweep_id, r.run_id) for r in batch])
            # the files as now written, rewritten ones too
            self.connection.executemany(_sql("upsert_trajectory_checksum"), checksums)
        logger.debug(
            "stored %d runs (%d new) in %.3f s", len(batch), new, time.perf_counter() - started
        )
        return new

    def _write_trajectory(self, record: RunRecord) -> str:
        return write_trajectory(self.trajectory_dir, record)


def _chunks(items: list[str]) -> Iterator[list[str]]:
    for start in range(0, len(items), _CHUNK):
        yield items[start : start + _CHUNK]


__all__ = [
    "APPLICATION_ID",
    "EXPORT_FORMATS",
    "METRIC_COLUMNS",
    "RESERVED_SUFFIXES",
    "RUN_COLUMNS",
    "STATUSES",
    "TRAJECTORY_COLUMNS",
    "TRAJECTORY_DIR_KEY",
    "TRAJECTORY_UNITS",
    "RunRecord",
    "Store",
    "WriteLock",
    "expected_schema_version",
    "lock_path",
    "now_utc",
    "query_sql",
    "sqlite_reason",
    "sqlite_uri",
    "trajectory_dir",
    "transaction",
    "write_frame",
]
