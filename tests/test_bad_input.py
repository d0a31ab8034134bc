"""Bad input at the command line: one ``cbfsweep: error:`` line, exit code 2, nothing written.

The options are found by introspecting every command of the app, so an option added later is
covered without editing this file. Commands run in-process through :func:`cbfsweep.cli.main`,
the console script's entry point, with the working directory in a fresh temporary folder.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import json
import math
import os
import subprocess
import sys
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import typer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cbfsweep.cli import app, main
from cbfsweep.cli.common import strict_float

QUICK = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@dataclass(frozen=True)
class Option:
    command: str
    flag: str
    kind: type
    info: typer.models.OptionInfo


def _commands() -> list[typer.models.CommandInfo]:
    """Every command of the app: the root's and those of each merged command module."""
    commands = list(app.registered_commands)
    for group in app.registered_groups:
        assert group.typer_instance is not None
        commands += group.typer_instance.registered_commands
    return commands


def _options() -> list[Option]:
    found = []
    for command in _commands():
        assert command.callback is not None
        name = command.name or command.callback.__name__.replace("_", "-")
        hints = typing.get_type_hints(command.callback, include_extras=True)
        for pname, hint in hints.items():
            infos = [
                m
                for m in getattr(hint, "__metadata__", ())
                if isinstance(m, typer.models.OptionInfo)
            ]
            if not infos:
                continue
            base = typing.get_args(hint)[0]
            kinds = {t for t in (typing.get_args(base) or (base,)) if t is not type(None)}
            if kinds in ({float}, {int}):
                flag = infos[0].default
                assert isinstance(flag, str) and flag.startswith("--"), (name, pname)
                found.append(Option(name, flag, kinds.pop(), infos[0]))
    return found


def _required(command: str, skip: str = "") -> list[str]:
    """Placeholder values for the required options of ``command`` (parsing fails first)."""
    callback = next(
        c.callback
        for c in _commands()
        if (c.name or c.callback.__name__.replace("_", "-")) == command  # type: ignore[union-attr]
    )
    assert callback is not None
    hints = typing.get_type_hints(callback, include_extras=True)
    args: list[str] = []
    for pname, parameter in inspect.signature(callback).parameters.items():
        if parameter.default is not inspect.Parameter.empty:
            continue
        info = next(m for m in hints[pname].__metadata__ if isinstance(m, typer.models.OptionInfo))
        kind = typing.get_args(hints[pname])[0]
        if info.default == skip:
            continue
        args += [f"{info.default}={'0.2' if kind is float else 'missing.file'}"]
    return args


OPTIONS = _options()
FLOATS = [o for o in OPTIONS if o.kind is float]
INTS = [o for o in OPTIONS if o.kind is int]


@contextlib.contextmanager
def _argv(args: list[str]) -> Iterator[None]:
    saved = sys.argv
    sys.argv = ["cbfsweep", *args]
    try:
        yield
    finally:
        sys.argv = saved


def run_main(args: list[str]) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of the console script's ``main`` on ``args``."""
    out, err = io.StringIO(), io.StringIO()
    with (
        _argv(args),
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
        pytest.raises(SystemExit) as exit_info,
    ):
        main()
    code = exit_info.value.code
    return (code if isinstance(code, int) else 1), out.getvalue(), err.getvalue()


def assert_one_error_line(code: int, err: str, *needles: str) -> str:
    lines = err.splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("cbfsweep: error: "), err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


@pytest.fixture(autouse=True)
def _in_empty_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Every command runs in an empty folder that must stay empty."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    yield
    assert sorted(p.name for p in work.iterdir()) == []


def test_the_app_has_float_and_int_options():
    assert {o.command for o in FLOATS} >= {"simulate", "runs", "export", "search", "predict"}
    assert {o.command for o in INTS} >= {"search", "compare-search", "runs", "export", "report"}


@pytest.mark.parametrize("option", FLOATS, ids=lambda o: f"{o.command} {o.flag}")
def test_every_float_option_parses_strictly(option: Option):
    assert option.info.parser is strict_float


@pytest.mark.parametrize("option", INTS, ids=lambda o: f"{o.command} {o.flag}")
def test_every_int_option_has_a_maximum(option: Option):
    assert option.info.max is not None and option.info.max < 2**63


NOT_STRICT = st.one_of(
    st.sampled_from(
        [
            *("0_2", "1_000", "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e999"),
            *("-1e400", " 1", "1 ", "٣", "0x1", "1e", ".", "", "+", "1.2.3", "1,5", "²", "0.2\n"),
        ]
    ),
    # what float() takes but is not plain decimal/scientific notation
    st.integers(min_value=1000, max_value=10**12).map(lambda n: f"{n:_}"),
    st.floats(min_value=1000, max_value=1e12).map(lambda x: f"{x:_}"),
    st.text(max_size=8).filter(lambda t: not _is_strict(t)),
)


def _is_strict(text: str) -> bool:
    try:
        return strict_float(text) is not None
    except typer.BadParameter:
        return False


@QUICK
@given(option=st.sampled_from(FLOATS), text=NOT_STRICT)
def test_a_float_option_refuses_what_is_not_a_plain_finite_number(option: Option, text: str):
    args = [option.command, f"{option.flag}={text}", *_required(option.command, option.flag)]
    code, _, err = run_main(args)
    assert_one_error_line(code, err, option.flag)


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_plain_notations_parse_to_the_same_float(x: float):
    for text in (repr(x), f"{x:e}", f"{x:.17g}", f"{x:f}"):
        assert strict_float(text) == float(text)
    assert strict_float(repr(x)) == x


def test_nan_is_refused_as_a_filter_instead_of_meaning_no_filter():
    for command in ("runs", "export"):
        code, _, err = run_main([command, "--r-o", "nan", *_required(command)])
        assert_one_error_line(code, err, "--r-o")
    code, _, err = run_main(["simulate", "--r-o", "0_2"])
    assert_one_error_line(code, err, "--r-o", "0_2")


@QUICK
@given(
    option=st.sampled_from(INTS),
    value=st.one_of(st.integers(min_value=2**63, max_value=10**40), st.just(10**30)),
)
def test_a_huge_integer_is_one_line_not_an_overflow(option: Option, value: int):
    args = [option.command, f"{option.flag}={value}", *_required(option.command, option.flag)]
    code, _, err = run_main(args)
    assert_one_error_line(code, err, option.flag)


@QUICK
@given(option=st.sampled_from(INTS), value=st.integers(max_value=-(2**63)))
def test_a_hugely_negative_integer_is_one_line(option: Option, value: int):
    args = [option.command, f"{option.flag}={value}", *_required(option.command, option.flag)]
    code, _, err = run_main(args)
    assert_one_error_line(code, err)


def test_strict_float_keeps_a_float_default():
    assert strict_float(0.2) == 0.2
    with pytest.raises(typer.BadParameter):
        strict_float(math.inf)


def test_no_command_prints_the_help_and_exits_2():
    code, out, err = run_main([])
    assert code == 2 and "Usage" in out and "simulate" in out
    assert err == ""


def test_the_cli_uses_no_private_typer_module():
    import cbfsweep.cli

    for source in Path(cbfsweep.cli.__file__).parent.glob("*.py"):
        assert "typer._" not in source.read_text(), source.name


# --- output paths: one helper (cli.common.check_output_path), checked before any work ---------


def _bad_outputs(tmp_path: Path, suffix: str) -> list[tuple[str, str]]:
    """(path, what the message says) for output paths that cannot be written."""
    regular = tmp_path / "a_file"
    regular.write_text("not a folder")
    folder = tmp_path / f"folder{suffix}"
    folder.mkdir(exist_ok=True)
    return [
        (str(regular / f"out{suffix}"), "is not a folder"),
        (str(regular / "deeper" / f"out{suffix}"), "is not a folder"),
        (f"/proc/cbfsweep-test/out{suffix}", "cannot write in /proc"),
        (str(tmp_path / "out"), "must end in"),
        (str(tmp_path / "out.txt"), "must end in"),
        (str(folder), "is a folder"),
    ]


@pytest.fixture()
def _no_simulation(monkeypatch: pytest.MonkeyPatch) -> None:
    from cbfsweep.core.simulate import Simulator

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("simulated before the output path was checked")

    monkeypatch.setattr(Simulator, "run", refuse)
    monkeypatch.setattr(Simulator, "run_batch", refuse)
    monkeypatch.setattr(Simulator, "run_planned", refuse)


@pytest.mark.usefixtures("_no_simulation")
def test_simulate_plot_refuses_a_path_it_cannot_write_before_simulating(tmp_path: Path):
    for path, message in _bad_outputs(tmp_path, ".png"):
        code, out, err = run_main(["simulate", "--plot", path])
        assert_one_error_line(code, err, "--plot", message)
        assert out == ""
    assert not Path("/proc/cbfsweep-test").exists()


@pytest.mark.usefixtures("_no_simulation")
def test_search_out_refuses_a_path_it_cannot_write_before_any_work(tmp_path: Path):
    db = tmp_path / "none.sqlite"
    for path, message in _bad_outputs(tmp_path, ".csv"):
        args = ["search", "--all-radii", "--db", str(db), "--out", path]
        code, _, err = run_main(args)
        assert_one_error_line(code, err, "--out", message)
    assert not db.exists()


def test_compare_search_out_dir_refuses_a_folder_it_cannot_write(tmp_path: Path):
    regular = tmp_path / "a_file"
    regular.write_text("not a folder")
    for path, message in (
        (regular, "is not a folder"),
        (regular / "sub", "is not a folder"),
        (Path("/proc/cbfsweep-test"), "cannot write in /proc"),
    ):
        code, _, err = run_main(["compare-search", "--db", "none.sqlite", "--out-dir", str(path)])
        assert_one_error_line(code, err, "--out-dir", message)
    clash = tmp_path / "clash"
    (clash / "search_compare.png").mkdir(parents=True)
    code, _, err = run_main(["compare-search", "--db", "none.sqlite", "--out-dir", str(clash)])
    assert_one_error_line(code, err, "--out-dir", "is a folder")


@settings(max_examples=60, deadline=None)
@given(
    name=st.text(
        alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00/"),
        min_size=1,
        max_size=300,
    ),
    suffixes=st.sampled_from([(".png",), (".csv", ".parquet"), ()]),
)
def test_check_output_path_either_accepts_a_writable_name_or_raises_config_error(
    name: str, suffixes: tuple[str, ...]
):
    import tempfile

    from cbfsweep.cli.common import check_output_path
    from cbfsweep.exceptions import ConfigError

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / name
        try:
            check_output_path(path, suffixes, option="--out")
        except ConfigError as exc:
            assert "\n" not in str(exc)
        else:  # accepted: writing it works, and the check itself wrote nothing
            assert list(Path(folder).iterdir()) == []
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(b"x")


# --- one stderr line: urdfdom's own messages and Python warnings do not precede it -----------

CONSOLE_SCRIPT = Path(sys.executable).with_name("cbfsweep")
URDFS = {
    # urdfdom prints "Error: Joint [j] is of type REVOLUTE but it does not specify limits" and
    # "Error: joint xml is not initialized correctly", each with an "at line ..." line
    "no_limits": '<robot name="x"><link name="a"/><link name="b"/><joint name="j" '
    'type="revolute"><parent link="a"/><child link="b"/></joint></robot>',
    # urdfdom prints "Error: Error=XML_ERROR_PARSING_TEXT ..."
    "not_xml": "not xml at all",
}


def _console_script(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(CONSOLE_SCRIPT), *args],
        capture_output=True,
        text=True,
        check=False,
        cwd=cwd,
        timeout=120,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )


@pytest.mark.parametrize("kind", sorted(URDFS))
def test_a_urdf_that_urdfdom_complains_about_gives_exactly_one_stderr_line(
    tmp_path: Path, kind: str
):
    urdf = tmp_path / f"{kind}.urdf"
    urdf.write_text(URDFS[kind])
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(f"[scenario]\nurdf = {json.dumps(str(urdf))}\n")
    proc = _console_script(["simulate", "--scenario", str(scenario)], tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("cbfsweep: error: urdf: cannot load") and "urdfdom:" in lines[0]
    assert proc.stdout == ""


def test_a_python_warning_before_an_error_is_not_an_extra_stderr_line(tmp_path: Path):
    """numpy warns (overflow in linspace) before the grid is refused; --verbose shows it."""
    grid = tmp_path / "g.toml"
    grid.write_text("[grid]\nr_o = {linspace = [1e308, -1e308, 3]}\nk1 = [1]\nk2 = [1]\n")
    args = ["run", "--grid", str(grid), "--db", str(tmp_path / "x.sqlite")]
    proc = _console_script(args, tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"cbfsweep: error: {grid}: grid r_o [m]: values must be positive and finite, got nan"
    ]
    verbose = _console_script([*args, "--verbose"], tmp_path)
    assert "RuntimeWarning" in verbose.stderr
    assert not (tmp_path / "x.sqlite").exists()


def test_native_stderr_is_captured_during_loading_and_restored_after(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
):
    from cbfsweep.core.config import Scenario
    from cbfsweep.core.robot import Robot
    from cbfsweep.exceptions import ConfigError

    urdf = tmp_path / "bad.urdf"
    urdf.write_text(URDFS["no_limits"])
    capfd.readouterr()
    with pytest.raises(ConfigError, match="does not specify limits"):
        Robot(Scenario(urdf=str(urdf)))
    os.write(2, b"fd 2 works again\n")
    assert capfd.readouterr().err == "fd 2 works again\n"


def test_export_out_refuses_a_path_it_cannot_write_before_opening_the_database(tmp_path: Path):
    db = tmp_path / "none.sqlite"  # the path is refused first: no "no such database"
    for path, message in _bad_outputs(tmp_path, ".csv"):
        code, _, err = run_main(["export", "--db", str(db), "--out", path])
        assert_one_error_line(code, err, "--out", message)


def test_a_full_disk_while_plotting_leaves_the_old_file_and_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    import errno

    from cbfsweep.render import figures

    def full_disk(fig: object, path: Path | str, dpi: int = 120) -> Path:
        Path(path).write_bytes(b"half a png")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(figures, "save", full_disk)
    plot = tmp_path / "run.png"
    plot.write_bytes(b"the old plot")
    code, out, err = run_main(["simulate", "--plot", str(plot)])
    assert_one_error_line(code, err, "--plot", "No space left on device")
    assert out == ""
    assert plot.read_bytes() == b"the old plot"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.png", "work"]


def test_a_refusal_stays_the_last_line_after_repeated_warnings(monkeypatch: pytest.MonkeyPatch):
    """A command that warned the same way several times and then refused: its one error line
    is the last line on stderr (the count of the repeats is left out, not printed after it)."""
    import logging
    import sys

    import cbfsweep.cli as cli
    from cbfsweep.cli.common import configure_logging

    def command(*, standalone_mode: bool) -> int:
        configure_logging(False)
        for run in range(3):
            logging.getLogger("cbfsweep.results.store").warning("run %d has no trajectory", run)
        sys.stderr.write("cbfsweep: error: the database is damaged\n")
        return 2  # what typer.Exit(2) of cli_errors gives with standalone_mode=False

    monkeypatch.setattr(cli, "app_for", lambda args: command)
    code, _, err = run_main(["runs"])
    lines = err.splitlines()
    assert code == 2
    assert len(lines) == 2 and "run 0 has no trajectory" in lines[0], err
    assert lines[-1] == "cbfsweep: error: the database is damaged", err
