"""The only TOML reader: a TOML file read whole (:func:`read_toml`) and a scenario file's
``[scenario]`` table (:func:`load_scenario`). Both are importable from :mod:`cbfsweep.core.config`.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from ..exceptions import ConfigError
from .motion_spec import motion_from_table
from .scenario import Scenario, scenario_from_dict

#: Largest TOML file read [bytes]: scenarios and grids are a few hundred bytes.
MAX_TOML_BYTES = 1 << 20


def read_toml(path: Path | str) -> dict[str, Any]:
    """Read a TOML file, turning every failure into a one-line :class:`ConfigError`.

    Only a regular file of at most :data:`MAX_TOML_BYTES` is read (``/dev/zero`` or a FIFO
    would never end).
    """
    path = Path(path)
    try:
        if path.exists() and not path.is_file():
            raise ConfigError(f"{path}: not a regular file")
        size = path.stat().st_size
        if size > MAX_TOML_BYTES:
            raise ConfigError(
                f"{path}: {size} bytes; a TOML file may have {MAX_TOML_BYTES} (MAX_TOML_BYTES)"
            )
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None
    except RecursionError:  # tomllib recurses into nested arrays and inline tables
        raise ConfigError(f"{path}: malformed TOML: nested too deeply") from None


def load_scenario(path: Path | str | None) -> Scenario:
    """The default scenario, overridden by the ``[scenario]`` table of a TOML file if given."""
    if path is None:
        return Scenario()
    document = read_toml(path)
    unknown = sorted(set(document) - {"scenario", "grid", "uncertainty"})
    if unknown:
        raise ConfigError(
            f"{path}: unknown table(s) {', '.join(unknown)}; expected [scenario] "
            "(and [grid], [uncertainty])"
        )
    table = document.get("scenario", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: [scenario] must be a table")
    if isinstance(table.get("motion"), dict):  # a motion file is relative to the TOML
        try:
            motion = motion_from_table(table["motion"], base=Path(path).parent)
        except (ConfigError, TypeError) as exc:
            raise ConfigError(f"{path}: {exc}") from None
        table = {**table, "motion": motion}
    return scenario_from_dict(table, source=str(path))
