"""Writing a report's folder: ``report.md`` and ``index.html``, whole or not at all.

A report is written into a temporary sibling folder (``.NAME.tmp-PID``), which replaces the
previous report only when every file is complete (the old folder is renamed away, the new one
renamed in, the old one deleted). A failure leaves the previous report as it was and no
temporary folder behind (:func:`write_whole`). The HTML references only files written next to
it.
"""

from __future__ import annotations

import html
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ..exceptions import ConfigError
from ..results.files import process_alive


@dataclass(frozen=True)
class Figure:
    """A figure of the report: file name (in the report folder), title and caption."""

    file: str
    title: str
    caption: str


@dataclass
class Report:
    """What :func:`build_report` wrote."""

    out_dir: Path
    scenario_hash: str = ""  #: the scenario drawn
    scenario_note: str = ""  #: its hash, runs and the fields that differ from the default
    figures: list[Figure] = field(default_factory=list)
    tables: list[tuple[str, str, pd.DataFrame]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  #: shown under the title

    @property
    def index_html(self) -> Path:
        return self.out_dir / "index.html"

    @property
    def report_md(self) -> Path:
        return self.out_dir / "report.md"


REPORT_TITLE = "cbfsweep report"


def check_out_dir(out_dir: Path | str, keep: Sequence[Path] = ()) -> Path:
    """The absolute report folder, if it can be (re)placed by a new report.

    Raises:
        ConfigError: ``out_dir`` is a file, the working folder or one of its parents, a
            folder that holds files but no previous report, below a regular file, or in a
            place where no file can be created (read-only, ``/proc``); or it is or holds one
            of the paths ``keep`` (the database and its trajectories).
    """
    out = Path(os.path.abspath(out_dir))
    if not out.name or out == Path.cwd() or out in Path.cwd().parents:
        raise ConfigError(
            f"{out_dir}: the report folder must not be the working folder or above it"
        )
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out_dir}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not _is_report(out):
        raise ConfigError(
            f"{out_dir}: holds files but no cbfsweep report (index.html), and a report replaces "
            "its whole folder; choose a new or empty folder"
        )
    ancestor = out.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(f"{out_dir}: {ancestor} is a file, not a folder")
    try:  # an anonymous file: no name ever appears in the folder
        with tempfile.TemporaryFile(dir=ancestor):
            pass
    except OSError as exc:
        raise ConfigError(f"{out_dir}: cannot write in {ancestor}: {exc.strerror or exc}") from None
    for kept in keep:
        if out == Path(os.path.abspath(kept)) or out in Path(os.path.abspath(kept)).parents:
            raise ConfigError(
                f"{out_dir}: holds {kept}, and a report replaces its whole folder; write the "
                "report elsewhere"
            )
    return out


def write_whole(out: Path, write: Callable[[Path], Report], shown: Path | str = "") -> Report:
    """Call ``write`` on a new, empty temporary sibling folder of ``out`` and, when it returns,
    put that folder in the place of ``out``; ``out`` is left as it was on any failure.

    Args:
        out: The report folder, as :func:`check_out_dir` returned it.
        write: Writes every file of the report into the folder it is given.
        shown: The folder as the user named it, for messages (default: ``out``).

    Returns:
        What ``write`` returned, with ``out_dir`` set to ``out``.

    Raises:
        ConfigError: A file or folder could not be written or renamed (``OSError``).
    """
    shown = shown or out
    staging = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_staging(out)
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir()
    except OSError as exc:
        raise ConfigError(f"{shown}: cannot write the report: {exc}") from None
    try:
        report = write(staging)
        _swap_into_place(staging, out)
    except OSError as exc:
        raise ConfigError(f"{shown}: cannot write the report: {exc}") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    report.out_dir = out
    return report


def _is_report(folder: Path) -> bool:
    index = folder / "index.html"
    try:
        head = index.read_text(encoding="utf-8", errors="replace")[:500]
    except OSError:
        return False
    return f"<title>{REPORT_TITLE}</title>" in head


def _remove_stale_staging(out: Path) -> None:
    """Delete temporary folders left by a report process that no longer runs."""
    for pattern in (f".{out.name}.tmp-*", f".{out.name}.old-*"):
        for folder in out.parent.glob(pattern):
            pid = folder.name.rsplit("-", 1)[-1]
            if pid.isdigit() and not process_alive(int(pid)):
                shutil.rmtree(folder, ignore_errors=True)


def _swap_into_place(staging: Path, out: Path) -> None:
    """Replace ``out`` (if any) by ``staging``: rename old away, rename new in, delete old."""
    if not out.exists():
        os.rename(staging, out)
        return
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    shutil.rmtree(old, ignore_errors=True)
    os.rename(out, old)
    try:
        os.rename(staging, out)
    except OSError:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _fmt(value: object) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "—"
        return f"{value:.4g}"
    return str(value)


def write_pages(report: Report, database: Path) -> None:
    """Write ``report.md`` and ``index.html`` of ``report`` (its figures are written already);
    both name the ``database`` the report was drawn from."""
    _write_markdown(report, database)
    _write_html(report, database)


def _write_markdown(report: Report, database: Path) -> None:
    lines = ["# cbfsweep report", "", f"Database: `{database}`", ""]
    for note in report.notes:
        lines += [note, ""]
    for fig in report.figures:
        lines += [f"## {fig.title}", "", f"![{fig.title}]({fig.file})", "", fig.caption, ""]
    for title, caption, table in report.tables:
        lines += [f"## {title}", "", caption, ""]
        if table.empty:
            lines += ["(empty)", ""]
            continue
        cols = [str(c) for c in table.columns]
        lines.append("| " + " | ".join(cols) + " |")
        lines.append("|" + "---|" * len(cols))
        for row in table.itertuples(index=False):
            lines.append("| " + " | ".join(_fmt(v) for v in row) + " |")
        lines.append("")
    report.report_md.write_text("\n".join(lines), encoding="utf-8")


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto; padding: 0 1em; }
img { max-width: 100%; border: 1px solid #ddd; }
table { border-collapse: collapse; font-size: 0.85em; margin-bottom: 1em; }
th, td { border: 1px solid #ccc; padding: 2px 6px; text-align: right; }
th { background: #f3f3f3; }
figcaption, p.caption { color: #444; }
"""


def _write_html(report: Report, database: Path) -> None:
    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{REPORT_TITLE}</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>cbfsweep report</h1>",
        f"<p>Database: <code>{html.escape(str(database))}</code></p>",
        *(f"<p class='note'>{html.escape(note)}</p>" for note in report.notes),
    ]
    for fig in report.figures:
        parts.append(
            f"<figure><h2>{html.escape(fig.title)}</h2>"
            f"<img src='{html.escape(fig.file)}' alt='{html.escape(fig.title)}'>"
            f"<figcaption>{html.escape(fig.caption)}</figcaption></figure>"
        )
    for title, caption, table in report.tables:
        parts.append(f"<h2>{html.escape(title)}</h2><p class='caption'>{html.escape(caption)}</p>")
        parts.append(table.to_html(index=False, float_format=lambda v: f"{v:.4g}", na_rep="—"))
    parts.append("</body></html>")
    report.index_html.write_text("\n".join(parts), encoding="utf-8")
