"""The trajectory files of a results database: one Parquet file per run, in a folder beside it.

``x/paper.sqlite`` keeps its trajectories in ``x/paper.sqlite-trajectories/<run_id>.parquet``
(a database of an earlier version: ``x/paper.parquet/``). Each file holds the run's columns
(:func:`cbfsweep.core.metrics.trajectory_columns` of its robot) as float32, and in its metadata the
run id, scenario, solver, gains and the column units; a file is trusted only when its bytes have
the SHA-256 stored with its run, or (a run stored before schema version 4) when that run id is
its run's (:func:`trajectory_problem`).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ..core.metrics import trajectory_columns, trajectory_units
from ..exceptions import StoreError
from .database import DAMAGED
from .files import process_alive, remove_quietly, write_atomically
from .records import RunRecord

#: ``meta`` key naming the trajectory folder (``{name}`` = the database's file name).
TRAJECTORY_DIR_KEY = "trajectory_dir"


def trajectory_folder(path: Path, meta: Mapping[str, str]) -> Path:
    """The folder ``meta`` names for the database at ``path`` (``{name}`` = its file name).

    Without the key (a database of an earlier version) the folder is the one that version
    used, the database's name with the suffix ``.parquet``. The folder's name derives from the
    full file name, so ``x.sqlite`` and ``x.db`` never share one, and is never the database.
    """
    template = meta.get(TRAJECTORY_DIR_KEY)
    if template is None:
        folder = path.with_suffix(".parquet")
    else:
        name = template.replace("{name}", path.name)
        if not name or "/" in name or "\x00" in name or name in (".", "..", path.name):
            raise StoreError(
                f"{path}: {DAMAGED} (meta {TRAJECTORY_DIR_KEY} = {template!r} "
                "is not a folder name beside it)"
            )
        folder = path.with_name(name)
    if folder == path:
        raise StoreError(
            f"{path}: this database, made by an earlier cbfsweep, would keep its trajectories "
            f"in a folder of its own name; rename it (e.g. to {path.stem}.sqlite) and its "
            f"folder, if any, together"
        )
    return folder


def trajectory_path(folder: Path, run_id: str) -> Path:
    """Where the trajectory of ``run_id`` is (or would be) stored in ``folder``."""
    return folder / f"{run_id}.parquet"


def folder_listing(folder: Path) -> set[str]:
    """The names in a trajectory folder (one directory listing instead of a stat each)."""
    try:
        return {entry.name for entry in os.scandir(folder)}
    except FileNotFoundError:
        return set()
    except OSError as exc:
        raise StoreError(f"{folder}: cannot list: {exc.strerror}") from None


def trajectory_problem(
    path: Path, run_id: str, names: set[str] | None = None, sha256: str | None = None
) -> str | None:
    """What is wrong with the trajectory file of a stored run, or None when it is its own.

    With the ``sha256`` stored when the file was written (schema version 4), the file's bytes
    must have that digest: a damaged page, a file cut short or another run's file is found
    (0.3 s for 1800 files of 90 kB with a warm cache, :func:`file_sha256`). Without it (a run
    stored by an earlier version), the ``run_id`` in its Parquet metadata must be this run's,
    from the footer only: 0.02 s for the 1764 files of the paper sweep when the footer holds
    the run's id in the encoding pyarrow writes (:func:`footer_names`), else
    ``pq.read_schema`` decides (0.2 ms a file).

    Args:
        path: The file (:func:`trajectory_path`).
        run_id: A stored run that did not fail.
        names: The folder's listing (:func:`folder_listing`), when the caller has it.
        sha256: The digest stored with the run (hex), or None.
    """
    missing = f"trajectory file missing ({path})"
    if names is not None and path.name not in names:
        return missing
    if sha256 is not None:
        try:
            found = file_sha256(path)
        except FileNotFoundError:
            return missing
        except OSError as exc:
            return f"trajectory file unreadable ({path}: {exc.strerror or exc})"
        if found == sha256:
            return None
        return _identity_problem(path, run_id, missing) or (
            f"trajectory file damaged ({path}: its content is not the one stored, "
            f"SHA-256 {found[:12]}... instead of {sha256[:12]}...)"
        )
    return _identity_problem(path, run_id, missing)


def _identity_problem(path: Path, run_id: str, missing: str) -> str | None:
    """Whether the Parquet metadata of ``path`` names another run (or none), or None."""
    if footer_names(path, run_id):
        return None
    try:
        metadata = pq.read_schema(path).metadata or {}
    except FileNotFoundError:
        return missing
    except (OSError, pa.ArrowException) as exc:
        return f"trajectory file unreadable ({path}: {exc})"
    holds = metadata.get(b"run_id", b"").decode(errors="replace")
    if holds != run_id:
        return f"{path} holds run {holds or '(no run id)'}, not run {run_id}"
    return None


def file_sha256(path: Path) -> str:
    """The SHA-256 (hex) of the bytes of ``path``."""
    with path.open("rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()


def write_trajectory(folder: Path, record: RunRecord) -> str:
    """Write ``record``'s trajectory to its file in ``folder`` (temporary name, fsync, rename);
    the SHA-256 of the file written (hex), to store with the run.

    Raises:
        StoreError: The trajectory's width is not its columns', or the file cannot be written.
    """
    assert record.trajectory is not None
    trajectory = np.asarray(record.trajectory)
    columns = record.columns
    nv = sum(1 for c in columns if c.startswith("q_"))
    if nv < 1 or tuple(columns) != trajectory_columns(nv):
        raise StoreError(f"run {record.run_id}: not the columns of an arm's trajectory: {columns}")
    if trajectory.ndim != 2 or trajectory.shape[1] != len(columns):
        raise StoreError(
            f"run {record.run_id}: trajectory must have shape (n, {len(columns)}), "
            f"got {trajectory.shape}"
        )
    metadata = {
        "run_id": record.run_id,
        "scenario_hash": record.scenario_hash,
        "solver": record.solver,
        "r_o": repr(record.spec.r_o),
        "k1": repr(record.spec.k1),
        "k2": repr(record.spec.k2),
        "units": json.dumps(trajectory_units(nv), ensure_ascii=False),
    }
    table = pa.table(
        {name: pa.array(trajectory[:, i].astype(np.float32)) for i, name in enumerate(columns)}
    ).replace_schema_metadata(metadata)

    digest = ""

    def write(temporary: Path) -> None:
        nonlocal digest
        pq.write_table(
            table,
            temporary,
            compression="zstd",
            compression_level=3,
            use_dictionary=False,
            use_byte_stream_split=True,
        )
        digest = file_sha256(temporary)

    write_atomically(trajectory_path(folder, record.run_id), write, what="the trajectory")
    return digest


def read_trajectory(path: Path, run_id: str) -> pd.DataFrame:
    """The trajectory in ``path``: its columns as float64, SI units."""
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as exc:
        raise StoreError(f"{path}: cannot read the trajectory of run {run_id}: {exc}") from None
    return table.to_pandas().astype("float64")


def remove_stale_temporaries(folder: Path) -> None:
    """Delete trajectory files half-written by a process that no longer runs."""
    if not folder.is_dir():
        return
    for temporary in folder.glob(".*.parquet.tmp-*"):
        pid = temporary.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not process_alive(int(pid)):
            remove_quietly(temporary)


def footer_names(path: Path, run_id: str) -> bool:
    """Whether the Parquet footer of ``path`` holds the key-value ``run_id`` = ``run_id``.

    A fast positive check (two small reads, no parsing): the footer is Thrift compact
    protocol, where a ``KeyValue {1: key, 2: value}`` of strings is the bytes
    ``18 <varint len> key 18 <varint len> value``. False means "not shown", never "wrong":
    :meth:`Store.trajectory_problem` then asks ``pq.read_schema``.
    """
    value = run_id.encode()
    pattern = b"\x18\x06run_id\x18" + _varint(len(value)) + value
    try:
        with path.open("rb") as handle:
            handle.seek(-8, os.SEEK_END)
            tail = handle.read(8)
            length = int.from_bytes(tail[:4], "little")
            if tail[4:] != b"PAR1" or length <= 0:
                return False
            handle.seek(-8 - length, os.SEEK_END)
            return pattern in handle.read(length)
    except OSError:
        return False


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


__all__ = [
    "TRAJECTORY_DIR_KEY",
    "file_sha256",
    "folder_listing",
    "read_trajectory",
    "remove_stale_temporaries",
    "trajectory_folder",
    "trajectory_path",
    "trajectory_problem",
    "write_trajectory",
]
