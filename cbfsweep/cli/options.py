"""The option aliases (``Annotated`` types) that more than one command module declares.

A command module takes its shared options from here and its helpers from
:mod:`~cbfsweep.cli.common`; no command module imports another.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Annotated

import typer

#: Where ``run``, ``runs`` and ``export`` keep the results when ``--db`` is not given.
DEFAULT_DB = Path("results/paper.sqlite")
#: ``--db`` of the commands that work on a swept database (required: no default).
DbOption = Annotated[Path, typer.Option("--db", help="Results database (cbfsweep run).")]
#: ``--db`` of ``run``, ``runs`` and ``export`` (their default is :data:`DEFAULT_DB`).
SweepDbOption = Annotated[
    Path, typer.Option("--db", help="Results database (SQLite; trajectories in DB-trajectories/).")
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]
VerboseOption = Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")]


#: Where ``predict --refine`` stores its runs when ``--db`` is not given.
REFINE_DB = Path("results/refine.sqlite")
#: Largest ``predict --refine``: each of its simulations is a whole run (0.2-0.3 s for the
#: paper's 12 s motion, docs/performance.md), so 1000 is minutes; docs/search.md uses 8.
MAX_REFINE = 1_000
RefineOption = Annotated[
    int | None,
    typer.Option(
        "--refine",
        max=MAX_REFINE,
        help="Then a local search from the prediction: at most N simulations (stored in --db).",
    ),
]
RefineDbOption = Annotated[
    Path,
    typer.Option("--db", help="--refine: results database of its runs (created if missing)."),
]


#: ``--scenario-hash`` and ``--scenario`` of the commands that read a swept database
#: (``dataset``, ``train``, ``validate``): which of its scenarios.
DbScenarioHashOption = Annotated[
    str | None,
    typer.Option(
        "--scenario-hash",
        help="Scenario to use when the database holds several (cbfsweep scenarios lists them).",
    ),
]
DbScenarioFileOption = Annotated[
    Path | None,
    typer.Option(
        "--scenario",
        help="TOML file whose [scenario] names the scenario instead of --scenario-hash.",
    ),
]


#: The flag of each field a library error names (:attr:`CbfsweepError.inputs`); the
#: parameter names of the library calls, the CLI's flags.
FIELD_FLAGS: Mapping[str, str] = {
    "alpha": "--alpha",
    "backend": "--backend",
    "db": "--db",
    "directory": "--dir",
    "engine": "--engine",
    "family": "--family",
    "jobs": "--jobs",
    "loso": "--loso",
    "margin": "--margin",
    "radii": "--radii",
    "refine": "--refine",
    "robust": "--robust",
    "safety": "--safety",
    "samples": "--samples",
    "scenario_file": "--scenario",
    "scenario_hash": "--scenario-hash",
    "scheduler": "--scheduler",
    "simulate_cv": "--simulate-cv",
    "solver": "--solver",
    "strategy": "--strategy",
    "top_k": "--top-k",
    "uncertainty": "--uncertainty",
}
