"""Files of results written whole or not at all, and the small file chores around them.

Every file cbfsweep writes for a user (an export, a table, a figure, a model, a trajectory) goes
to a temporary name beside its target and is renamed into place when complete
(:func:`write_atomically`), so an interruption or a full disk never leaves half a file under
the final name.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pyarrow as pa

from ..exceptions import CbfsweepError, StoreError

logger = logging.getLogger(__name__)


EXPORT_FORMATS = (".parquet", ".csv")


def write_atomically(
    path: Path | str,
    write: Callable[[Path], object],
    *,
    error: type[CbfsweepError] = StoreError,
    what: str = "",
    label: str | None = None,
    keep_suffix: bool = False,
) -> Path:
    """Write ``path`` through ``write(temporary)`` and rename it into place when complete.

    The one write-to-a-temporary-then-rename of the package (trajectories, exports, tables,
    figures, model files). The temporary file ``.<name>.tmp-<pid>`` (with ``keep_suffix``
    ``.<name>.tmp-<pid><suffix>``, so matplotlib and pandas pick the same format) is beside
    ``path`` (same file system, so the rename is atomic), fsynced before the rename, and
    removed on any failure, whose clean-up never raises. The parent folder is created if
    missing.

    Args:
        path: The final file.
        write: Writes the whole content to the path it is given.
        error: The exception raised on failure (a :class:`CbfsweepError`).
        what: What is written, for the message (``"the model"``); default the file itself.
        label: How the message names the file (default: its path), e.g. with its option.

    Raises:
        ``error``: ``"<label>: cannot write <what>: <reason>"``; any other exception of
            ``write`` after removing the temporary file.
    """
    path = Path(path)
    suffix = path.suffix if keep_suffix else ""
    temporary = path.with_name(f".{path.name}.tmp-{os.getpid()}{suffix}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write(temporary)
        with temporary.open("rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except (OSError, pa.ArrowException, ValueError) as exc:
        remove_quietly(temporary, quiet=True)
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        name = label if label is not None else str(path)
        raise error(f"{name}: cannot write{' ' + what if what else ''}: {reason}") from None
    except BaseException:
        remove_quietly(temporary, quiet=True)
        raise
    return path


def write_frame(frame: pd.DataFrame, out: Path | str) -> None:
    """Write ``frame`` to ``out`` by its suffix (.parquet or .csv), via a temporary name."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in EXPORT_FORMATS:
        raise StoreError(
            f"{out}: unknown export format {out.suffix or '(none)'!r}; "
            f"use one of {', '.join(EXPORT_FORMATS)}"
        )
    if out.is_dir():
        raise StoreError(f"{out}: is a folder; give a file name")

    def write(temporary: Path) -> None:
        if suffix == ".parquet":
            frame.to_parquet(temporary, index=False, compression="zstd")
        else:
            frame.to_csv(temporary, index=False)

    write_atomically(out, write)


def file_head(
    path: Path, size: int, *, error: type[CbfsweepError], missing: str, what: str = ""
) -> bytes:
    """The first ``size`` bytes of the regular file ``path`` (to check its format).

    Raises:
        ``error``: ``"<path>: <missing>"`` when it is not a regular file, or
            ``"<path>: cannot read<what>: <reason>"``.
    """
    if not path.is_file():
        raise error(f"{path}: {missing}")
    try:
        with path.open("rb") as handle:
            return handle.read(size)
    except OSError as exc:
        raise error(f"{path}: cannot read{what}: {exc.strerror or exc}") from None


def remove_quietly(path: Path, *, quiet: bool = False) -> None:
    """Remove a file left by an interrupted writer; never raises (a read-only folder keeps it)."""
    try:
        path.unlink(missing_ok=True)
    except OSError as exc:
        logger.debug("cannot remove %s: %s", path, exc)
        return
    if not quiet:
        logger.info("removed %s, left by an interrupted writer", path)


def process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists but is not ours
        return True
    return True


def fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


__all__ = [
    "EXPORT_FORMATS",
    "file_head",
    "fsync_dir",
    "process_alive",
    "remove_quietly",
    "write_atomically",
    "write_frame",
]
