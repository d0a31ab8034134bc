"""The layering of docs/architecture.md, read from the import graph with ``ast``.

A lower layer never imports a higher one; SQL text and the database connection live only in
the results layer; the results layer never loads the simulator (so ``cbfsweep runs`` does not
load Pinocchio).
"""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "cbfsweep"

#: Layer of each top-level part of the package, lowest first (docs/architecture.md).
LAYERS = {
    "exceptions": 0,
    "__init__": 0,
    "core": 1,
    "results": 2,
    "pipeline": 3,
    "search": 4,
    "render": 5,
    "cli": 6,
}
#: What the results layer may take from core: configuration and records, not the simulator.
RESULTS_MAY_IMPORT_FROM_CORE = {"cbfsweep.core.config", "cbfsweep.core.metrics"}
#: SQL statements (our SQL is written in capitals; prose such as "select the best" is not).
SQL = re.compile(
    r"\b(SELECT\s.+\sFROM|INSERT\s+(OR\s+\w+\s+)?INTO|UPDATE\s+\w+\s+SET|DELETE\s+FROM"
    r"|CREATE\s+(TABLE|INDEX|VIEW)|ALTER\s+TABLE|PRAGMA\s+\w+\s*=\s*\w+)\b",
    re.S,
)


def _module(path: Path, root: Path = PACKAGE) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _typing_only(tree: ast.AST) -> set[int]:
    """The ids of the nodes under ``if TYPE_CHECKING:`` (imports that never run)."""
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skipped.update(id(inner) for stmt in node.body for inner in ast.walk(stmt))
    return skipped


def _imports(path: Path, root: Path = PACKAGE, *, typing: bool = True) -> list[str]:
    """Absolute names of the cbfsweep modules ``path`` imports (relative imports resolved).

    Every import counts, inside functions too; ``typing=False`` leaves out those under
    ``if TYPE_CHECKING:``, which never run.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = _module(path, root).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    skipped = set() if typing else _typing_only(tree)
    out = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name.startswith("cbfsweep"):
                out.append(name)
                out.extend(f"{name}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Import):
            out.extend(a.name for a in node.names if a.name.startswith("cbfsweep"))
    return out


def _layer(module: str) -> int | None:
    parts = module.split(".")
    if len(parts) < 2:
        return 0
    return LAYERS.get(parts[1])


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_belongs_to_a_layer():
    for path in SOURCES:
        assert _layer(_module(path)) is not None, f"{path}: not in a layer of docs/architecture.md"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_lower_layer_imports_a_higher_one(path: Path):
    here = _layer(_module(path))
    assert here is not None
    for name in _imports(path):
        there = _layer(name)
        if there is None:
            continue  # an attribute import such as `from . import __version__`
        assert there <= here, f"{_module(path)} (layer {here}) imports {name} (layer {there})"


def test_results_layer_does_not_load_the_simulator():
    for path in (PACKAGE / "results").rglob("*.py"):
        for name in _imports(path):
            if name.startswith("cbfsweep.core"):
                allowed = any(
                    name == m or name.startswith(m + ".") for m in RESULTS_MAY_IMPORT_FROM_CORE
                )
                assert allowed, (
                    f"{_module(path)} imports {name}: the results layer must not load the simulator"
                )


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_sql_and_the_connection_live_only_in_the_results_layer(path: Path):
    if _module(path).startswith("cbfsweep.results"):
        return
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            assert not SQL.search(node.value), f"{path}:{node.lineno}: SQL text outside results/"
        if isinstance(node, ast.Attribute) and node.attr == "connection":
            pytest.fail(f"{path}:{node.lineno}: touches a database connection outside results/")
        if isinstance(node, ast.Import | ast.ImportFrom):
            names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
            assert "sqlite3" not in names, f"{path}:{node.lineno}: imports sqlite3 outside results/"


def test_the_checker_sees_a_violation(tmp_path: Path):
    """The checker itself: an upward import, SQL text and a connection are each reported."""
    fake = tmp_path / "cbfsweep" / "core" / "fake.py"
    fake.parent.mkdir(parents=True)
    fake.write_text("from ..cli import common\nQUERY = 'SELECT run_id FROM runs'\n")
    names = _imports(fake, root=tmp_path / "cbfsweep")
    assert "cbfsweep.cli.common" in names
    assert _layer("cbfsweep.cli.common") > _layer("cbfsweep.core.fake")
    assert SQL.search("SELECT run_id FROM runs") and not SQL.search("select the best gains from")
    assert SQL.search("PRAGMA query_only = ON") and not SQL.search("``PRAGMA query_only``")


def _import_graph(sources: list[Path], root: Path = PACKAGE) -> dict[str, set[str]]:
    """Module → the cbfsweep modules it imports when it runs (function bodies included)."""
    modules = {_module(p, root): p for p in sources}
    return {
        name: {n for n in _imports(path, root, typing=False) if n in modules and n != name}
        for name, path in modules.items()
    }


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` as ``[a, b, ..., a]``, or None (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_no_import_cycles():
    """No module imports itself through others, counting imports inside functions."""
    cycle = _cycle(_import_graph(SOURCES))
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_the_cycle_checker_sees_a_cycle_inside_a_function(tmp_path: Path):
    root = tmp_path / "cbfsweep"
    (root / "core").mkdir(parents=True)
    (root / "core" / "a.py").write_text("from .b import x\n")
    (root / "core" / "b.py").write_text("def f():\n    from .a import y\n    return y\n")
    (root / "core" / "c.py").write_text("from typing import TYPE_CHECKING\nfrom .d import x\n")
    (root / "core" / "d.py").write_text("if TYPE_CHECKING:\n    from .c import y\n")
    sources = sorted(root.rglob("*.py"))
    assert _import_graph(sources, root)["cbfsweep.core.d"] == set()  # typing only: never runs
    assert _cycle(_import_graph(sources, root)) == [
        "cbfsweep.core.a",
        "cbfsweep.core.b",
        "cbfsweep.core.a",
    ]


@pytest.mark.parametrize("path", sorted((PACKAGE / "cli").glob("*_cmd.py")), ids=lambda p: p.name)
def test_no_command_module_imports_another(path: Path):
    """Shared options live in cli/options.py, shared helpers in cli/common.py and the like."""
    others = {_module(p) for p in (PACKAGE / "cli").glob("*_cmd.py") if p != path}
    for name in _imports(path):
        module = name if name in others else name.rsplit(".", 1)[0]
        assert module not in others, f"{_module(path)} imports {name}: a command module"


#: A command-line flag inside a string: ``--db``, ``--simulate-cv``.
FLAG = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")


@functools.cache
def _cli_flags() -> frozenset[str]:
    """Every flag the CLI declares (the string constants of cli/ that are a whole flag).

    Read once a session: each library module's check uses it, and cli/ does not change.
    """
    flags = set()
    for path in (PACKAGE / "cli").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (
                isinstance(node, ast.Constant)
                and isinstance(node.value, str)
                and re.fullmatch(r"--[a-z][a-z0-9-]*", node.value)
            ):
                flags.add(node.value)
    return frozenset(flags)


def _strings_but_docstrings(tree: ast.AST) -> list[ast.Constant]:
    docstrings = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                docstrings.add(id(body[0].value))
    return [
        node
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant)
        and isinstance(node.value, str)
        and id(node) not in docstrings
    ]


LIBRARY = sorted(
    p for part in ("core", "results", "pipeline", "search") for p in (PACKAGE / part).rglob("*.py")
)


def test_the_cli_declares_the_flags_the_check_looks_for():
    assert {"--db", "--simulate-cv", "--scenario-hash", "--scheduler", "--refine"} <= _cli_flags()


@pytest.mark.parametrize("path", LIBRARY, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_library_code_names_fields_not_cli_flags(path: Path):
    """Errors and log lines of the library name the field; the CLI maps it to its flag."""
    flags = _cli_flags()
    for node in _strings_but_docstrings(ast.parse(path.read_text(encoding="utf-8"))):
        named = [f for f in FLAG.findall(node.value) if f in flags]
        assert not named, f"{path}:{node.lineno}: names the CLI flag(s) {', '.join(named)}"


@pytest.mark.parametrize(
    "path", sorted((PACKAGE / "render").rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE))
)
def test_report_errors_name_fields_not_cli_flags(path: Path):
    """The report's prose may name commands (it tells a reader what to run), its errors not:
    an error names its input by field; the command line that writes a file it reads
    ("cbfsweep build-dataset --json") is a hint, not an input."""
    flags = _cli_flags()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Raise) and node.exc is not None:
            for string in _strings_but_docstrings(node.exc):
                inputs = re.sub(r"cbfsweep [a-z-]+( --[a-z][a-z0-9-]*)*", "", string.value)
                named = [f for f in FLAG.findall(inputs) if f in flags]
                assert not named, f"{path}:{string.lineno}: an error names {', '.join(named)}"


def test_a_library_error_carries_its_field_and_the_cli_names_the_flag():
    from cbfsweep.cli.common import error_line
    from cbfsweep.exceptions import ConfigError
    from cbfsweep.search.refine import check_refine_budget

    with pytest.raises(ConfigError) as caught:
        check_refine_budget(0)
    exc = caught.value
    assert (exc.field, exc.value) == ("refine", 0)
    assert str(exc) == "refine needs a whole number of simulations ≥ 1, got 0"
    assert error_line(exc) == "--refine needs a whole number of simulations ≥ 1, got 0"
    assert error_line(exc.prefixed("grid g: ")) == "grid g: --refine needs a whole number of " + (
        "simulations ≥ 1, got 0"
    )


#: The modules that may hold SQL text: the schema's own checks and upgrades (sqlite_master,
#: meta). Every other statement is a named query of sql/queries/.
SQL_TEXT_MODULES = {"cbfsweep.results.database", "cbfsweep.results.older_schema"}


@pytest.mark.parametrize("path", sorted((PACKAGE / "results").rglob("*.py")), ids=lambda p: p.name)
def test_queries_live_in_sql_queries(path: Path):
    if _module(path) in SQL_TEXT_MODULES:
        return
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            assert not SQL.search(node.value), (
                f"{path}:{node.lineno}: SQL text; put it in sql/queries/NAME.sql"
            )


#: The modules of ``Store``: its connection (store_base), reads, writes and opening (store).
STORE_MODULES = {
    "cbfsweep.results.store",
    "cbfsweep.results.store_base",
    "cbfsweep.results.store_reads",
    "cbfsweep.results.store_writes",
}


@pytest.mark.parametrize("path", sorted((PACKAGE / "results").rglob("*.py")), ids=lambda p: p.name)
def test_only_store_uses_its_connection(path: Path):
    """Scores, features and the rest read and write through ``Store`` methods."""
    if _module(path) in STORE_MODULES:
        return
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Attribute) and node.attr == "connection":
            pytest.fail(f"{path}:{node.lineno}: uses a Store's connection; add a Store method")


def test_the_sweep_engine_names_its_tasks_as_its_own():
    """loky and Dask pickle a task's function by reference (module and name): the tasks of
    ``pipeline/worker.py`` go out as ``cbfsweep.pipeline.sweep``'s, so that a worker resolves
    them there (where a ``dask worker --preload`` may replace them: tests/test_dask_cluster.py)."""
    import pickle

    from cbfsweep.pipeline import sweep, worker

    for task in (worker.simulate_one, worker.simulate_batch):
        assert getattr(sweep, task.__name__) is task
        assert pickle.dumps(task) == pickle.dumps(getattr(sweep, task.__name__))
        assert b"cbfsweep.pipeline.sweep" in pickle.dumps(task), task.__name__


#: The longest function outside cli/ (typer's option lists) and core/kernel/ [lines, its
#: decorators not counted], and the most parameters of a public one (self and cls not counted).
MAX_FUNCTION_LINES = 80
MAX_PUBLIC_PARAMETERS = 8
#: Where neither holds: the typer commands (their option lists) and the compiled kernel, whose
#: @njit functions take plain arrays by design (docs/architecture.md).
SIZE_EXEMPT = ("cli", "core/kernel")
#: Public functions that keep more parameters, each for the reason docs/architecture.md gives.
WIDE_ALLOWED = {
    # the ECBF row's formula: one argument per symbol of the equation, each with its shape
    # and unit (p, ṗ, p̈_nom, J, M⁻¹, c, r_m, κ1, κ2)
    "core/barriers.py:ecbf_constraint",
    # the reference loop's step, the twin of core/kernel/run.py's: the step's state as
    # arguments, built every step, as the kernel's are
    "core/reference.py:control",
}


def _parameters(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """How many parameters a caller can give ``node`` (self and cls not counted)."""
    a = node.args
    names = [x.arg for x in (*a.posonlyargs, *a.args, *a.kwonlyargs)]
    if names and names[0] in ("self", "cls"):
        names = names[1:]
    return len(names) + (a.vararg is not None) + (a.kwarg is not None)


def _size_findings(source: str, where: str) -> list[str]:
    """The functions of ``source`` over :data:`MAX_FUNCTION_LINES` lines (nested ones too),
    and the public ones (module functions and methods, ``__init__`` included) with more than
    :data:`MAX_PUBLIC_PARAMETERS` parameters, as ``where:name`` findings."""
    tree = ast.parse(source)
    public: set[int] = set()
    for parent in [tree, *(n for n in tree.body if isinstance(n, ast.ClassDef))]:
        for node in parent.body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and (
                not node.name.startswith("_") or node.name == "__init__"
            ):
                public.add(id(node))
    findings = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        lines = (node.end_lineno or node.lineno) - node.lineno + 1
        if lines > MAX_FUNCTION_LINES:
            findings.append(f"{where}:{node.name} has {lines} lines")
        wide = _parameters(node) > MAX_PUBLIC_PARAMETERS
        if wide and id(node) in public and f"{where}:{node.name}" not in WIDE_ALLOWED:
            findings.append(f"{where}:{node.name} has {_parameters(node)} parameters")
    return findings


SIZED = [
    p
    for p in SOURCES
    if not any(p.relative_to(PACKAGE).as_posix().startswith(e + "/") for e in SIZE_EXEMPT)
]


@pytest.mark.parametrize("path", SIZED, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_functions_are_short_and_public_ones_narrow(path: Path):
    """No function over 80 lines; a public one with more than 8 parameters takes a settings
    dataclass instead (``FitSettings``, ``Execution``, ``ReportSettings``, ...)."""
    where = path.relative_to(PACKAGE).as_posix()
    findings = _size_findings(path.read_text(encoding="utf-8"), where)
    assert not findings, "; ".join(findings)


def test_the_size_checker_sees_a_long_and_a_wide_function():
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_FUNCTION_LINES))
    source = (
        f"def long():\n{body}\n"
        "def wide(a, b, c, d, e, f, g, h, *, i):\n    return a\n\n"
        "def _wide(a, b, c, d, e, f, g, h, i):\n    return a\n\n"
        "class C:\n    def method(self, a, b, c, d, e, f, g, h):\n        return a\n"
    )
    assert _size_findings(source, "m.py") == [
        f"m.py:long has {MAX_FUNCTION_LINES + 1} lines",
        "m.py:wide has 9 parameters",
    ]


def test_every_wide_function_allowed_is_still_wide():
    """The allow-list holds no stale entry: each names a public function that needs it."""
    for entry in WIDE_ALLOWED:
        where, name = entry.split(":")
        tree = ast.parse((PACKAGE / where).read_text(encoding="utf-8"))
        found = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == name]
        assert found, f"{entry}: no such module-level function"
        assert _parameters(found[0]) > MAX_PUBLIC_PARAMETERS, f"{entry}: no longer needs it"


SCRIPTS = sorted(
    p for part in ("tools", "benchmarks") for p in (PACKAGE.parent / part).glob("*.py")
)


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: str(p.relative_to(PACKAGE.parent)))
def test_scripts_import_names_that_exist(path: Path):
    """A script outside the package (tools/, benchmarks/) is not imported by any test: each
    ``from cbfsweep... import name`` it holds must still name a module and a name in it."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("cbfsweep"):
            module = importlib.import_module(node.module or "")
            for alias in node.names:
                assert hasattr(module, alias.name) or importlib.util.find_spec(
                    f"{node.module}.{alias.name}"
                ), f"{path.name}: {node.module} has no {alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("cbfsweep"):
                    importlib.import_module(alias.name)
