"""What every command shares: the console, logging set-up, error → exit-code mapping, options."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import typer
from rich.console import Console, ConsoleDimensions
from rich.logging import RichHandler

from .. import NOTICE_LOGGER
from ..exceptions import CbfsweepError, ConfigError
from ..results import files
from .options import FIELD_FLAGS

if TYPE_CHECKING:
    from ..core.config import Scenario

#: Width of a console that writes to a pipe or a file: wide enough that no table of the CLI is
#: squeezed and no line is wrapped or cut (rich would assume 80 columns).
PIPE_WIDTH = 4096


class _Console(Console):
    """A rich console as wide as its terminal; unbounded on a pipe or a file.

    On a terminal, rich's own width (the terminal's, or ``COLUMNS``). Elsewhere (``| less``,
    ``> log``, ``make run`` under a scheduler) tables keep their natural width and lines stay
    whole, unless ``COLUMNS`` asks for a width.
    """

    @property
    def size(self) -> ConsoleDimensions:
        size = super().size
        if self.is_terminal or os.environ.get("COLUMNS", "").isdigit():
            return size
        return ConsoleDimensions(PIPE_WIDTH, size.height)

    @size.setter
    def size(self, new_size: tuple[int, int]) -> None:
        Console.size.fset(self, new_size)  # type: ignore[attr-defined]


console = _Console()
err_console = _Console(stderr=True)

#: Seconds between two progress lines on a console that is not a terminal.
PROGRESS_LINE_INTERVAL = 5.0


class ProgressLines:
    """Progress on a pipe or a log file: whole, plain lines instead of a redrawn bar.

    :meth:`show` prints a line when :data:`PROGRESS_LINE_INTERVAL` seconds (read when the
    object is made; 0 prints every line) have passed on the monotonic clock since the last
    printed line (or since the object was made); a ``final`` line is always printed.
    """

    def __init__(self, target: Console) -> None:
        self.target = target
        self.interval = PROGRESS_LINE_INTERVAL
        self.printed_at = time.monotonic()

    def show(self, line: str, *, final: bool = False) -> None:
        now = time.monotonic()
        if final or now - self.printed_at >= self.interval:
            self.target.print(line, markup=False, highlight=False, soft_wrap=True)
            self.printed_at = now


class StatusLine(Protocol):
    """What a command's status shows: ``update(text)`` replaces the text."""

    def update(self, text: str, /) -> None: ...


class _PlainStatus:
    """A status on a pipe or a file: each text a :class:`ProgressLines` line on stderr."""

    def __init__(self) -> None:
        self.lines = ProgressLines(err_console)

    def update(self, text: str, /) -> None:
        self.lines.show(text)


@contextlib.contextmanager
def status(text: str) -> Iterator[StatusLine]:
    """A spinner with ``text`` on stderr on a terminal; elsewhere the updates as plain lines."""
    if err_console.is_terminal:
        with err_console.status(text) as spinner:
            yield spinner
    else:
        yield _PlainStatus()


EXIT_BAD_INPUT = 2
#: A command that ran but found no good run (search) or a gain that is not one (validate).
EXIT_NOT_GOOD = 1

#: Largest count an option takes (--top-k, --budget, --seeds, --i, --j, --jobs of a command):
#: far above any real use, far below what overflows numpy's int64 or SQLite's INTEGER.
MAX_COUNT = 1_000_000
#: Largest --seed: NumPy, Optuna and scikit-learn all take a 32-bit unsigned seed.
MAX_SEED = 2**32 - 1
#: Largest row id (--sweep): SQLite's INTEGER is a signed 64-bit number.
MAX_ROW_ID = 2**63 - 1

# Decimal or scientific notation with ASCII digits only: no underscores (float("0_2") == 2.0),
# no nan/inf, no spaces, no non-ASCII digits (float("٣") == 3.0).
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")


def strict_float(text: str | float) -> float:
    """Parse a float option strictly: ``0.2``, ``-3``, ``1e-3``, ``.5``; finite only.

    The ``parser=`` of every float option of the CLI: typer turns the ``BadParameter`` into
    "Invalid value for '--r-o': ...", one line naming the option.
    """
    if isinstance(text, float) and not isinstance(text, bool):  # a default, already a float
        value = text
    elif not isinstance(text, str) or not _NUMBER.fullmatch(text):
        raise typer.BadParameter(
            f"expected a number in decimal or scientific notation (0.2, 1e-3), got {text!r}"
        )
    else:
        value = float(text)
    if not math.isfinite(value):
        raise typer.BadParameter(f"expected a finite number, got {text!r}")
    return value


def _printable(text: str) -> str:
    """``text`` with control characters escaped (``\\n``), so a message stays one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def check_output_path(path: Path, suffixes: Sequence[str] = (), *, option: str) -> Path:
    """Refuse an output file that cannot be written, before any work; write nothing.

    Refused: a path that is a folder or another non-regular file, a suffix not in ``suffixes``
    (case-insensitive, when given; matplotlib would silently append ``.png`` to a missing one),
    a parent that is a regular file, and a nearest existing folder in which no file can be
    created (read-only, ``/proc``, no permission). The probe is an anonymous temporary file
    (``O_TMPFILE`` where the file system has it), so no name appears in the folder.

    Args:
        path: The file the command will write (its missing parent folders are created later).
        suffixes: Accepted suffixes with the dot, e.g. ``(".png",)``; empty: any.
        option: The option that named the path, for the message (``--plot``).

    Returns:
        ``path`` unchanged.

    Raises:
        ConfigError: One line naming the option, the path and what is wrong.
    """
    label = f"{option} {_printable(str(path))}"
    where = "there"
    try:
        if path.is_dir():
            raise ConfigError(f"{label}: is a folder; give a file name")
        if path.exists() and not path.is_file():
            raise ConfigError(f"{label}: exists and is not a regular file")
        if suffixes and path.suffix.lower() not in suffixes:
            raise ConfigError(
                f"{label}: the file name must end in {' or '.join(suffixes)}, got "
                f"{_printable(path.suffix) or 'no suffix'}"
            )
        folder = path.absolute().parent
        while not folder.exists() and not folder.is_symlink() and folder != folder.parent:
            folder = folder.parent
        if not folder.is_dir():
            raise ConfigError(f"{label}: {_printable(str(folder))} is not a folder")
        where = f"in {_printable(str(folder))}"
        with tempfile.TemporaryFile(dir=folder):
            pass
        longest = os.pathconf(folder, "PC_NAME_MAX")
        for part in path.absolute().relative_to(folder).parts:
            if len(os.fsencode(part)) > longest:
                raise ConfigError(f"{label}: a name is longer than {longest} bytes")
    except OSError as exc:
        raise ConfigError(f"{label}: cannot write {where}: {exc.strerror or exc}") from None
    return path


class _LogHandler(RichHandler):
    """Rich log records on a terminal; on a pipe or a file, one plain line per record.

    With ``collapse``, a warning given again from the same call (the same logger and message
    template, e.g. ``"run %s: %s; it is simulated again"`` for many runs) is shown the first
    time only; :func:`report_repeated_warnings` then says how many more there were.
    """

    def __init__(self, *args: Any, collapse: bool = True, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.collapse = collapse
        self.repeats: dict[tuple[str, str], int] = {}

    def emit(self, record: logging.LogRecord) -> None:
        if self.collapse and record.levelno == logging.WARNING:
            key = (record.name, str(record.msg))
            if key in self.repeats:
                self.repeats[key] += 1
                return
            self.repeats[key] = 0
        if self.console.is_terminal:
            super().emit(record)
            return
        try:
            self.console.file.write(f"{record.levelname:<8} {self.format(record)}\n")
            self.console.file.flush()
        except Exception:
            self.handleError(record)

    def report_repeats(self) -> None:
        """One warning per collapsed message: ``N more warnings like '<template>'``."""
        repeats, self.repeats = self.repeats, {}
        self.collapse = False
        for (name, template), count in repeats.items():
            if count:
                self.emit(
                    logging.LogRecord(
                        name,
                        logging.WARNING,
                        __file__,
                        0,
                        "%d more warning(s) like %r were not shown",
                        (count, template),
                        None,
                    )
                )


#: The handler of the last :func:`configure_logging`.
_log_handler: _LogHandler | None = None


def report_repeated_warnings() -> None:
    """Say how often each collapsed warning repeated (at the end of a command)."""
    if _log_handler is not None:
        _log_handler.report_repeats()


def configure_logging(verbose: bool) -> None:
    """Log warnings (or debug with ``verbose``) of cbfsweep to stderr.

    A warning that repeats is shown once (all of them with ``verbose``), and the count of the
    others at the end of the command (:func:`report_repeated_warnings`, from ``main``).

    Python warnings (``warnings.warn`` of numpy, pandas, scikit-learn, ...) go through logging
    too, as the ``py.warnings`` logger, shown only with ``verbose``: without it, a library's
    warning would stand as an extra stderr line before the one ``cbfsweep: error:`` line.
    """
    global _log_handler
    handler = _LogHandler(
        console=err_console, show_time=False, show_path=False, collapse=not verbose
    )
    _log_handler = handler
    logger = logging.getLogger("cbfsweep")
    logger.handlers.clear()
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG if verbose else logging.WARNING)
    logger.propagate = False
    logging.getLogger(NOTICE_LOGGER).setLevel(logging.DEBUG if verbose else logging.INFO)
    logging.captureWarnings(True)
    warnings_logger = logging.getLogger("py.warnings")
    warnings_logger.handlers.clear()
    warnings_logger.addHandler(handler)
    warnings_logger.setLevel(logging.WARNING if verbose else logging.CRITICAL)
    warnings_logger.propagate = False


@contextlib.contextmanager
def cli_errors(flags: Mapping[str, str] | None = None) -> Iterator[None]:
    """Turn a :class:`CbfsweepError` into one line on stderr and exit code 2.

    The fields the error names are written as their flags: :data:`FIELD_FLAGS`, updated by
    ``flags`` (a command whose option for a field has another name).
    """
    try:
        yield
    except CbfsweepError as exc:
        sys.stderr.write(f"cbfsweep: error: {error_line(exc, flags)}\n")
        raise typer.Exit(EXIT_BAD_INPUT) from None


def error_line(exc: CbfsweepError, flags: Mapping[str, str] | None = None) -> str:
    """The one line the CLI shows of ``exc``: its fields written as the CLI's flags."""
    names = {**FIELD_FLAGS, **(flags or {})}
    return exc.naming(names).replace("\n", " ")


def write_atomically(path: Path, write: Callable[[Path], object], *, option: str) -> Path:
    """Call ``write(temporary)`` then rename the temporary file to ``path``: all or nothing.

    The temporary name is ``.NAME.tmp-PID.SUFFIX`` beside ``path`` (same file system, same
    suffix, so matplotlib and pandas pick the same format). Missing parent folders are created.
    On failure (a full disk, a folder that vanished) the temporary file is removed, ``path`` is
    as it was, and the error is one line (:func:`cbfsweep.results.files.write_atomically`).

    Raises:
        ConfigError: ``path`` could not be written; names the option and the reason.
    """
    return files.write_atomically(
        path,
        write,
        error=ConfigError,
        label=f"{option} {_printable(str(path))}",
        keep_suffix=True,
    )


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if hasattr(value, "item"):  # numpy scalar
        return _json_safe(value.item())
    return value


def print_json(payload: dict[str, Any]) -> None:
    """Print exactly one JSON object on stdout (non-finite numbers become null)."""
    sys.stdout.write(json.dumps(_json_safe(payload), sort_keys=False) + "\n")


def protects_arm(scenario: Scenario) -> bool:
    """Whether the filter of ``scenario`` keeps body spheres besides the end effector's out of
    the obstacles (``bodies = "arm"`` or a list): then its runs' ``min_clearance_arm`` is the
    arm's clearance, and the commands show it (else it is the end-effector sphere's alone)."""
    return scenario.bodies != "ee"
