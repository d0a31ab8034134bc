"""The documentation holds: its commands exist, and the outputs it shows are what they print.

Parses README.md and docs/*.md: the option tables of docs/cli.md against each command's
``--help``, every ``cbfsweep`` line of a console block against the commands' options, the file
paths of the usage lines against the Makefile's variables, and the key facts of documented
outputs (``simulate --json``, the ``search --json`` keys, ``sweeps.n_runs``) against the
commands run here. Cheap: a few simulations and a 2-radius oracle database.
"""

from __future__ import annotations

import itertools
import json
import re
import shlex
import sqlite3
from contextlib import closing
from functools import cache
from pathlib import Path

import pytest
import typer
from test_search_oracle import GAINS, RADII, write_sweep
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.results.store import Store

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
CLI_DOC = DOCS / "cli.md"
PAGES = [README, *sorted(DOCS.glob("*.md"))]

runner = CliRunner()

#: An option name: ``--r-o`` or ``-j``, not the ``-o`` inside ``--r-o``.
OPTION = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*|-[a-z])(?![\w-])")


@cache
def commands() -> dict[str, typer.core.TyperCommand]:
    group = typer.main.get_command(app)
    return dict(group.commands)  # type: ignore[attr-defined]


def command_options(name: str) -> set[str]:
    """Every option name of ``cbfsweep <name>`` (the parser's, so help text cannot hide one)."""
    options = {"--help"}
    for param in commands()[name].params:
        options.update(param.opts, param.secondary_opts)
    return options


@cache
def help_options(name: str) -> frozenset[str]:
    """The option names ``cbfsweep <name> --help`` prints."""
    result = runner.invoke(app, [name, "--help"], terminal_width=200)
    assert result.exit_code == 0, result.output
    return frozenset(OPTION.findall(result.output))


def cli_sections() -> dict[str, str]:
    """docs/cli.md by command: the text under ``## `cbfsweep NAME` `` up to the next ``## ``."""
    parts = re.split(r"^## ", CLI_DOC.read_text(), flags=re.MULTILINE)
    out = {}
    for part in parts[1:]:
        heading, _, body = part.partition("\n")
        match = re.fullmatch(r"`cbfsweep ([a-z-]+)`", heading.strip())
        if match:
            out[match.group(1)] = body
    return out


def option_rows(body: str) -> list[list[str]]:
    """The rows of the option tables of a section (tables whose header starts with ``option``)."""
    rows: list[list[str]] = []
    in_table = False
    for line in body.splitlines():
        if not line.startswith("|"):
            in_table = False
            continue
        cells = [cell.strip() for cell in line.strip().strip("|").split(" | ")]
        if cells[0] == "option":
            in_table = True
        elif in_table and not set(cells[0]) <= set("-: "):
            rows.append(cells)
    return rows


def documented_options(body: str) -> set[str]:
    names: set[str] = set()
    for row in option_rows(body):
        for span in re.findall(r"`([^`]*)`", row[0]):
            names.update(OPTION.findall(span))
    return names


CLI_SECTIONS = cli_sections()


def test_cli_md_documents_every_command() -> None:
    assert set(CLI_SECTIONS) == set(commands())


@pytest.mark.parametrize("name", sorted(CLI_SECTIONS))
def test_option_table_matches_help(name: str) -> None:
    documented = documented_options(CLI_SECTIONS[name])
    assert documented, f"docs/cli.md: no option table for cbfsweep {name}"
    assert documented <= help_options(name), (
        f"cbfsweep {name}: documented but not in --help: {sorted(documented - help_options(name))}"
    )
    undocumented = command_options(name) - documented - {"--help", "--verbose", "-v"}
    assert not undocumented, f"cbfsweep {name}: options missing from docs/cli.md: {undocumented}"


#: A console line that runs cbfsweep, after an optional prompt (``$``, ``head$``).
COMMAND_LINE = re.compile(r"\s*(\S*\$\s+)?\S*cbfsweep\s")


def console_commands(page: Path) -> list[tuple[int, list[str]]]:
    """(line number, argv after ``cbfsweep``) of every cbfsweep line in a console block."""
    found = []
    in_console = False
    for number, line in enumerate(page.read_text().splitlines(), 1):
        if line.startswith("```"):
            in_console = line.strip() == "```console" and not in_console
            continue
        if not in_console:
            continue
        if not COMMAND_LINE.match(line):
            continue  # output, or another program
        words = shlex.split(line.split("  #")[0].split(" # ")[0])
        if words[0].endswith("$"):  # a prompt: "$", "head$"
            words = words[1:]
        found.append((number, words[1:]))
    return found


CONSOLE_LINES = [
    pytest.param(argv, id=f"{page.name}:{number}")
    for page in PAGES
    for number, argv in console_commands(page)
]


def test_the_usage_blocks_are_found() -> None:
    readme = [argv for _, argv in console_commands(README)]
    assert len(readme) >= 15 and {argv[0] for argv in readme} >= {"simulate", "run", "search"}


@pytest.mark.parametrize("argv", CONSOLE_LINES)
def test_console_line_uses_real_options(argv: list[str]) -> None:
    assert argv and argv[0] in commands(), f"no command cbfsweep {argv[:1]}"
    used = {word.split("=")[0] for word in argv[1:] if OPTION.fullmatch(word.split("=")[0])}
    assert used <= command_options(argv[0]), sorted(used - command_options(argv[0]))


def make_variables(grid: str = "paper") -> dict[str, str]:
    """The Makefile's variables, expanded for ``GRID=grid`` (only the unconditional ones)."""
    raw: dict[str, str] = {}
    for line in (ROOT / "Makefile").read_text().splitlines():
        match = re.fullmatch(r"([A-Z_]+)\s*[:?]?=\s*(.*)", line)
        if match and match.group(1) not in raw:
            raw[match.group(1)] = match.group(2).strip()
    raw["GRID"] = grid

    def expand(value: str) -> str:
        return re.sub(r"\$\((\w+)\)", lambda m: expand(raw.get(m.group(1), "")), value)

    return {name: expand(value) for name, value in raw.items()}


def option_value(argv: list[str], option: str) -> str | None:
    for word, following in itertools.pairwise(argv):
        if word == option:
            return following
    return None


def test_make_run_paths_are_the_documented_ones() -> None:
    make = make_variables()
    assert make["DB"] == "results/paper.sqlite"
    models = {value for name, value in make.items() if name.startswith("MODEL")}
    readme = README.read_text()
    for path in (make["DB"], make["TABLE"], make["MODEL"], make["REPORT"]):
        assert path in readme, f"README.md does not name {path} (Makefile)"
    for page in PAGES:
        for number, argv in console_commands(page):
            where = f"{page.name}:{number}"
            from_paper_db = option_value(argv, "--db") == make["DB"]
            if argv[0] == "dataset" and from_paper_db:
                assert option_value(argv, "--out") == make["TABLE"], where
            if argv[0] == "train" and from_paper_db:
                assert option_value(argv, "--dataset") == make["TABLE"], where
            if argv[0] in ("train", "predict", "validate", "report"):
                # train's --model is the kind (mlp, gp, interp); its file is --out
                path = option_value(argv, "--out" if argv[0] == "train" else "--model")
                assert path is None or path in models, f"{where}: {path} not one of {models}"


#: Paths the docs once gave that make run does not write (a model file is .skops now).
STALE_PATHS = re.compile(r"\bdata/top5\.csv|\bmodels/gains|[\w.-]+/[\w.-]+\.joblib\b")


def test_no_page_names_the_old_paths() -> None:
    for page in PAGES:
        stale = STALE_PATHS.findall(page.read_text())
        assert not stale, f"{page.name} still names {stale}"


def documented_output(page: Path, command: str) -> str:
    """The line a console block shows right after ``$ <command>``."""
    lines = page.read_text().splitlines()
    for line, following in itertools.pairwise(lines):
        if line.strip() == f"$ {command}":
            return following
    raise AssertionError(f"{page.name}: no `$ {command}` in a console block")


@pytest.mark.slow  # a whole run, through the simulate command
def test_simulate_json_example_matches_its_run() -> None:
    command = "cbfsweep simulate --r-o 0.2 --k1 10 --k2 10 --json"
    shown = documented_output(CLI_DOC, command)
    outcome = re.search(r'"outcome": "(\w+)"', shown)
    clearance = re.search(r'"min_clearance": (\d+\.(\d+))', shown)
    assert outcome and clearance, shown
    result = runner.invoke(app, shlex.split(command)[1:])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["outcome"] == outcome.group(1) == "good"
    assert payload["good_run"] is True
    decimals = len(clearance.group(2))
    assert round(payload["min_clearance"], decimals) == float(clearance.group(1))


@pytest.mark.parametrize(
    ("gains", "said", "outcome"),
    [("--k1 1 --k2 1", "collides", "collided"), ("--k1 10 --k2 100", "stalls", "stalled")],
)
def test_readme_simulate_lines_say_the_outcome(gains: str, said: str, outcome: str) -> None:
    lines = [
        line
        for line in README.read_text().splitlines()
        if f"simulate {gains}" in line or f"simulate --r-o 0.2 {gains}" in line
    ]
    assert lines and all(said in line.partition("#")[2] for line in lines), lines
    result = runner.invoke(app, ["simulate", *gains.split(), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["outcome"] == outcome


def search_json_keys() -> tuple[set[str], set[str], set[str]]:
    """The ``search --json`` keys docs/cli.md lists: (always, oracle mode only, --all-radii)."""
    row = next(r for r in option_rows(CLI_SECTIONS["search"]) if r[0] == "`--json`")
    lists = [span for span in re.findall(r"`([^`]*)`", row[2]) if ", " in span]
    assert len(lists) == 3, row[2]
    base, oracle, all_radii = ({key.strip() for key in span.split(",")} for span in lists)
    return base, oracle, all_radii


@pytest.fixture(scope="module")
def oracle_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("docs") / "grid.sqlite"
    with Store.create_or_open(path) as store:
        grid = [RunSpec(r, k1, k2) for r in RADII for k1, k2 in itertools.product(GAINS, GAINS)]
        write_sweep(store, "fixture", grid, Scenario())
    return path


def search(*args: str, exit_codes: tuple[int, ...] = (0,)) -> dict[str, object]:
    result = runner.invoke(app, ["search", *args, "--json"])
    assert result.exit_code in exit_codes, result.output
    payload: dict[str, object] = json.loads(result.stdout)
    return payload


def test_search_json_keys_are_the_documented_ones(oracle_db: Path, tmp_path: Path) -> None:
    base, oracle, all_radii = search_json_keys()
    one = search("--r-o", "0.2", "--db", str(oracle_db), "--oracle")
    assert set(one) == base | oracle
    table = tmp_path / "table.csv"
    every = search("--all-radii", "--db", str(oracle_db), "--oracle", "--out", str(table))
    assert set(every) == all_radii
    radii = every["radii"]
    assert isinstance(radii, list) and len(radii) == len(RADII)
    assert all(set(entry) == base | oracle for entry in radii)
    real_db = str(tmp_path / "real.sqlite")
    # exit code 1 when the one run is not good: here only its keys matter
    real = search(
        "--r-o", "0.2", "--strategy", "random", "--budget", "1", "--db", real_db, exit_codes=(0, 1)
    )
    assert set(real) == base


@pytest.mark.slow  # a real search: it simulates its runs
def test_search_sweep_row_holds_the_budget_not_the_run_count(tmp_path: Path) -> None:
    """docs/results.md: ``sweeps.n_runs`` of a search is its budget, 0 without one."""
    db = tmp_path / "search.sqlite"
    payload = search(
        "--r-o", "0.2", "--strategy", "greedy", "--gamma", "99", "--db", str(db), exit_codes=(0, 1)
    )
    with closing(sqlite3.connect(db)) as connection:
        ((n_runs, linked),) = connection.execute(
            "SELECT n_runs, (SELECT count(*) FROM sweep_runs WHERE sweep_id = id) FROM sweeps"
        )
    assert linked == payload["simulations"] and linked >= 2
    assert n_runs == 0
    assert "0 when it has none" in (DOCS / "results.md").read_text()


def shown_number(shown: str, key: str) -> float:
    """The number a documented JSON line gives for ``key``."""
    match = re.search(rf'"{key}": (-?[\d.]+)', shown)
    assert match, f"{key} not in {shown}"
    return float(match.group(1))


#: The 17 grid runs at 0.2 m that the default greedy search consults in oracle mode on the paper
#: grid: κ1 ∈ {1, 10, 20, 30, 40, 50} nearest to its proposals 1 + 10·n, κ2 ∈ {1, 10, 20}.
GREEDY_VISITS = [(1, 1), (1, 10)] + [(k1, k2) for k1 in (10, 20, 30, 40, 50) for k2 in (1, 10, 20)]


@pytest.mark.slow
def test_oracle_greedy_example_matches_its_run(tmp_path: Path) -> None:
    """docs/cli.md's oracle greedy search at 0.2 m: answer, score among its runs, simulations.

    The paper grid's 196 runs at 0.2 m take half a minute; the search consults only the 17 of
    ``GREEDY_VISITS``, and each of its proposals (κ1 = 1, 11, …, 51; κ2 = 1, 11, 21) has the same
    nearest grid run among those 17 as among the 196, so a sweep of the 17 gives the same search.
    Its regret needs the grid's best, i.e. all 196 runs: docs/search.md has it, not tested here.
    """
    command = (
        "cbfsweep search --r-o 0.2 --strategy greedy --db results/paper.sqlite --oracle --json"
    )
    shown = documented_output(CLI_DOC, command)
    facts = {key: shown_number(shown, key) for key in ("k1", "k2", "score", "simulations")}
    grid = tmp_path / "visits.toml"
    grid.write_text(
        '[grid]\nname = "greedy-visits"\nr_o = [0.2]\npaired = true\n'
        f"k1 = {[k1 for k1, _ in GREEDY_VISITS]}\nk2 = {[k2 for _, k2 in GREEDY_VISITS]}\n"
    )
    db = tmp_path / "visits.sqlite"
    swept = runner.invoke(app, ["run", "--grid", str(grid), "--db", str(db), "--jobs", "1"])
    assert swept.exit_code == 0, swept.output
    argv = shlex.split(command)[1:]
    argv[argv.index("--db") + 1] = str(db)
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert (payload["k1"], payload["k2"], payload["simulations"]) == (
        facts["k1"],
        facts["k2"],
        facts["simulations"],
    )
    assert round(payload["score"], 3) == facts["score"]


# --- figures that drift: each held against the code --------------------------------------


def test_the_runs_table_of_results_md_is_runs_frame_s_columns_in_order(tmp_path: Path) -> None:
    """docs/results.md lists the columns of ``runs`` in the order ``store.runs_frame()`` (and so
    ``cbfsweep runs --json`` and ``export``) returns them."""
    text = (DOCS / "results.md").read_text()
    table = text.split("**runs**: one row per distinct run", 1)[1].split("\n\n", 2)[1]
    documented = [
        name
        for line in table.splitlines()
        if line.startswith("| `")
        for name in re.findall(r"`([a-z0-9_]+)`", line.split(" | ")[0])
    ]
    with Store.create_or_open(tmp_path / "empty.sqlite") as store:
        assert documented == list(store.runs_frame().columns)


#: ``| `a.py`, `b.py` | ~700–840 | why |``: the modules of a row of the architecture table and
#: its line count (``~N``, ``~A–B`` or ``A–B``).
SIZE_ROW = re.compile(r"\| ((?:`[\w/.]+\.py`(?:, )?)+) \| ~?(\d+)(?:–(\d+))? \|")
SIZE_SLACK = 0.15  # the page says "~": a module may grow or shrink this much before it is stale


def test_the_module_sizes_of_architecture_md_are_the_modules_sizes() -> None:
    text = (DOCS / "architecture.md").read_text()
    section = text.split("## Modules over about 400 lines", 1)[1].split("\n## ", 1)[0]
    rows = SIZE_ROW.findall(section)
    assert len(rows) >= 5, section
    listed = set()
    for modules, low, high in rows:
        for module in re.findall(r"`([\w/.]+\.py)`", modules):
            lines = len((ROOT / "cbfsweep" / module).read_text().splitlines())
            lo, hi = int(low) * (1 - SIZE_SLACK), int(high or low) * (1 + SIZE_SLACK)
            said = f"~{low}" + (f"–{high}" if high else "")
            assert lo <= lines <= hi, f"architecture.md: {module} has {lines} lines, not {said}"
            listed.add(module)
    for path in sorted((ROOT / "cbfsweep").rglob("*.py")):
        module = path.relative_to(ROOT / "cbfsweep").as_posix()
        lines = len(path.read_text().splitlines())
        if lines > 400 * (1 + SIZE_SLACK):
            assert module in listed, f"{module} has {lines} lines: not in the table"


#: ``| `pipeline/loso.py` | what it owns |``: a row of architecture.md's table of every module.
MODULE_ROW = re.compile(r"^\| `([\w/]+\.py)` \| (.+) \|$", re.MULTILINE)


def documented_modules(text: str) -> list[str]:
    """The modules listed under architecture.md's ``## Every module``, in the page's order."""
    section = text.split("## Every module", 1)[1].split("\n## ", 1)[0]
    return [name for name, what in MODULE_ROW.findall(section) if what.strip()]


def package_modules() -> set[str]:
    """Every module of the package, as a path under ``cbfsweep/``."""
    package = ROOT / "cbfsweep"
    return {p.relative_to(package).as_posix() for p in package.rglob("*.py")}


def test_architecture_md_lists_every_module_and_no_other() -> None:
    documented = documented_modules((DOCS / "architecture.md").read_text())
    assert len(documented) == len(set(documented)), "a module is listed twice"
    tree = package_modules()
    assert not tree - set(documented), f"not in architecture.md: {sorted(tree - set(documented))}"
    assert not set(documented) - tree, f"listed but absent: {sorted(set(documented) - tree)}"
    assert documented == sorted(documented), "the table is in path order"


def test_the_module_table_check_sees_a_missing_and_an_absent_module() -> None:
    text = (DOCS / "architecture.md").read_text()
    missing = text.replace("| `pipeline/loso.py` |", "| pipeline/loso.py |", 1)
    assert "pipeline/loso.py" not in documented_modules(missing)
    extra = text.replace("## Every module\n", "## Every module\n| `pipeline/gone.py` | x |\n", 1)
    assert "pipeline/gone.py" in set(documented_modules(extra)) - package_modules()


def test_the_scenarios_example_counts_the_runs_make_run_stores() -> None:
    """docs/cli.md's ``scenarios`` example after make run: the paper grid's runs plus validate's
    local grid (3 × 3 gain pairs) at each held-out radius of the Makefile."""
    from cbfsweep.pipeline.grids import BUILTIN
    from cbfsweep.pipeline.validate import local_grid

    text = CLI_DOC.read_text()
    block = text.split("$ cbfsweep scenarios --db results/paper.sqlite\n", 1)[1].split("```")[0]
    (count,) = re.findall(r"^ [0-9a-f]{16}\s+(\d+)\s", block, flags=re.MULTILINE)
    held_out = re.search(r"^else\nVALIDATE_RADII \?= (.+)$", (ROOT / "Makefile").read_text(), re.M)
    assert held_out, "the Makefile's paper VALIDATE_RADII"
    radii = held_out.group(1).split(",")
    per_radius = len(local_grid(10.0, 10.0))  # away from the gain range's edges: 9 pairs
    assert int(count) == len(BUILTIN["paper"]) + per_radius * len(radii) == 1800
    assert (
        f"the {len(BUILTIN['paper'])} runs of the paper grid and the {per_radius * len(radii)}"
        in (" ".join(text.split()))
    )


#: The trajectory sizes docs/results.md gives: "40–100 kB per 12 s run of the paper scenario".
TRAJECTORY_SIZE = re.compile(r"(\d+)–(\d+) kB per 12 s run of the paper scenario")


@pytest.mark.slow
def test_a_trajectory_file_is_the_size_results_md_gives(tmp_path: Path) -> None:
    """A good, a collided and a stalled 12 s run of the paper scenario, stored by ``run``: each
    trajectory file in the documented range (the paper sweep's runs are of these three kinds)."""
    found = TRAJECTORY_SIZE.search(" ".join((DOCS / "results.md").read_text().split()))
    assert found, "docs/results.md: no trajectory size"
    low, high = (1000 * int(kb) for kb in found.groups())
    grid = tmp_path / "kinds.toml"
    grid.write_text(
        '[grid]\nname = "kinds"\nr_o = [0.2]\npaired = true\nk1 = [10, 1, 10]\nk2 = [10, 1, 100]\n'
    )
    db = tmp_path / "kinds.sqlite"
    result = runner.invoke(app, ["run", "--grid", str(grid), "--db", str(db), "--jobs", "1"])
    assert result.exit_code == 0, result.output
    with Store.open(db, read_only=True) as store:
        runs = store.runs_frame()
    assert sorted(runs["status"]) == ["collided", "good", "stalled"]
    folder = db.with_name(db.name + "-trajectories")
    sizes = {
        row.status: (folder / f"{row.run_id}.parquet").stat().st_size for row in runs.itertuples()
    }
    assert all(low <= size <= high for size in sizes.values()), sizes
