"""The write lock of a results database: one writer at a time, any number of readers."""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import sys
from pathlib import Path

from ..exceptions import StoreError
from .files import remove_quietly

logger = logging.getLogger(__name__)


class WriteLock:
    """The exclusive write lock of a database: ``flock`` on ``<db name>.lock`` beside it.

    Held from :meth:`Store.open` (writable) or :meth:`Store.create_or_open` until
    :meth:`Store.close`; the operating system releases it when the process dies, however it
    dies. The file holds the holder's pid and command line, for the message of a refused
    second writer. Readers take no lock.
    """

    def __init__(self, path: Path, fd: int, created: bool) -> None:
        self.path = path
        self._fd: int | None = fd
        self._created = created

    @classmethod
    def acquire(cls, db_path: Path) -> WriteLock:
        """Take the lock of ``db_path`` without waiting.

        Raises:
            StoreError: The folder is read-only, or another process holds the lock (its pid
                and command are in the message).
        """
        path = lock_path(db_path)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            created = True
        except FileExistsError:
            created = False
            fd = -1
        except OSError as exc:
            raise _lock_error(db_path, path, exc) from None
        if fd < 0:
            try:
                fd = os.open(path, os.O_RDWR)
            except OSError as exc:
                raise StoreError(
                    f"{db_path}: cannot open its lock file {path.name}: {exc.strerror}"
                ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _read_holder(fd)
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES) and holder.startswith(
                f"pid {os.getpid()}:"
            ):
                raise StoreError(
                    f"{db_path}: already open for writing in this process ({holder}); "
                    "close that Store first"
                ) from None
            if exc.errno in (errno.EAGAIN, errno.EACCES):
                raise StoreError(
                    f"{db_path}: another process is writing this database ({holder}); wait for "
                    "it to finish or stop it (read-only commands work meanwhile)"
                ) from None
            raise StoreError(f"{db_path}: cannot lock {path.name}: {exc.strerror}") from None
        command = " ".join(sys.argv).replace("\n", " ")[:500]
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n{command}\n".encode(errors="replace"), 0)
        except OSError as exc:  # the lock holds all the same
            logger.debug("cannot record the holder in %s: %s", path, exc)
        return cls(path, fd, created)

    def release(self, *, refused: bool = False) -> None:
        """Release the lock; ``refused``: the open failed, so remove a lock file it created."""
        if self._fd is None:
            return
        if refused and self._created:
            remove_quietly(self.path)
        os.close(self._fd)
        self._fd = None

    def __del__(self) -> None:  # a Store dropped without close (a notebook) frees the lock
        self.release()


def lock_path(db_path: Path | str) -> Path:
    """The write-lock file of a database: ``x/paper.sqlite`` -> ``x/paper.sqlite.lock``."""
    db_path = Path(db_path)
    return db_path.with_name(f"{db_path.name}.lock")


def _lock_error(db_path: Path, path: Path, exc: OSError) -> StoreError:
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return StoreError(
            f"{db_path}: the folder {db_path.parent} is read-only, so the database cannot be "
            "written (read-only commands such as runs, export and report work on it)"
        )
    return StoreError(f"{db_path}: cannot create the lock file {path.name}: {exc.strerror}")


def _read_holder(fd: int) -> str:
    try:
        text = os.pread(fd, 600, 0).decode(errors="replace")
    except OSError:
        text = ""
    pid, _, command = text.partition("\n")
    if not pid.strip().isdigit():
        return "pid unknown"
    command = command.strip()
    return f"pid {pid.strip()}: {command}" if command else f"pid {pid.strip()}"


__all__ = ["WriteLock", "lock_path"]
