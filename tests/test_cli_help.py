"""Every command's ``--help`` shows its help strings whole: units, table names, flags as flags.

The bracketed words (``[m]``, ``[1/s²]``, ``[scenario]``, ``[grid.scenario]``) are collected
from the declared help of every option and command, so an option added later is covered without
editing this file.
"""

from __future__ import annotations

import re
from functools import cache

import click
import pytest
import typer
from typer.testing import CliRunner

from cbfsweep.cli import app

runner = CliRunner()

#: A bracketed unit or table name inside a help string.
BRACKETED = re.compile(r"\[[^\[\]]+\]")


@cache
def commands() -> dict[str, click.Command]:
    group = typer.main.get_command(app)
    return dict(group.commands)  # type: ignore[attr-defined]


def rendered_help(args: list[str]) -> str:
    result = runner.invoke(app, [*args, "--help"], terminal_width=200, env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    return result.output


def declared_help(command: click.Command) -> list[str]:
    """The command's own help and that of each of its options, as the code declares them."""
    texts = [command.help or ""]
    texts += [getattr(param, "help", None) or "" for param in command.params]
    return texts


def squeezed(text: str) -> str:
    """``text`` without whitespace: a help line wrapped at a space still matches."""
    return re.sub(r"\s+", "", text)


def test_the_help_strings_have_bracketed_units_and_tables() -> None:
    """The check below has something to check: simulate's radius unit, run's scenario table."""
    assert "[m]" in BRACKETED.findall(" ".join(declared_help(commands()["simulate"])))
    assert "[scenario]" in BRACKETED.findall(" ".join(declared_help(commands()["run"])))


@pytest.mark.parametrize("name", sorted(commands()))
def test_every_bracketed_unit_and_table_name_is_shown(name: str) -> None:
    output = rendered_help([name])
    shown = squeezed(output)
    for text in declared_help(commands()[name]):
        for word in BRACKETED.findall(text.replace("\\[", "[")):
            assert squeezed(word) in shown, f"cbfsweep {name} --help lost {word} of {text!r}"
    assert "\\[" not in output, f"cbfsweep {name} --help shows a markup escape"


@pytest.mark.parametrize("name", sorted(commands()))
def test_flags_are_shown_without_a_value(name: str) -> None:
    output = rendered_help([name])
    assert "<bool>" not in output
    for param in commands()[name].params:
        if isinstance(param, click.Option) and param.is_flag:
            for opt in param.opts:
                line = next(line for line in output.splitlines() if re.search(rf"{opt}\b", line))
                assert not re.search(rf"{opt}\s+<", line), f"{name}: {line.strip()!r}"


def test_the_root_help_lists_every_command_with_its_summary() -> None:
    output = rendered_help([])
    assert "<bool>" not in output
    for name, command in commands().items():
        summary = command.get_short_help_str(limit=200)
        assert re.search(rf"^\s+{re.escape(name)}\s+{re.escape(summary)}", output, re.M), name
