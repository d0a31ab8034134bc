"""dataset, train, predict, validate: bad paths, huge numbers, broken files: one line, exit 2.

Each case runs the console entry point :func:`cbfsweep.cli.main` in this process (typer's own
usage errors are one line only there) and checks that no file in the folder changed.
"""

from __future__ import annotations

import hashlib
import re
import sys
from pathlib import Path

import pandas as pd
import pytest
from model_db import FakeRun, build_db

from cbfsweep.cli import main
from cbfsweep.pipeline.surrogate import FitSettings, fit_model
from cbfsweep.results.score import write_scores
from cbfsweep.results.store import Store

HUGE = str(10**30)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("inputs")
    db = build_db(folder / "fake.sqlite", [FakeRun(r, 10.0, 5.0 + r) for r in (0.1, 0.2, 0.3)])
    with Store.open(db) as store:
        write_scores(store)
    table = pd.DataFrame(
        {"r_o": [0.1, 0.2, 0.3], "k1": [10.0, 12.0, 14.0], "k2": 5.0, "score": 1.0, "rank": 1}
    )
    table.to_csv(folder / "table.csv", index=False)
    fit_model(table, FitSettings("interp")).save(folder / "gains.skops")
    (folder / "a_file").write_text("not a folder")
    (folder / "a_folder").mkdir()
    (folder / "garbage.parquet").write_bytes(b"not parquet")
    (folder / "garbage.sqlite").write_bytes(b"not sqlite at all, " * 10)
    (folder / "truncated.skops").write_bytes((folder / "gains.skops").read_bytes()[:60])
    (folder / "broken.toml").write_text("[scenario\nkp = ")
    return {p.name: p for p in folder.iterdir()}


def _snapshot(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        if p.is_file()
        else ""
        for p in sorted(folder.rglob("*"))
    }


def _run_main(argv: list[str], monkeypatch, capsys) -> tuple[int, list[str]]:
    monkeypatch.setattr(sys, "argv", ["cbfsweep", *argv])
    with pytest.raises(SystemExit) as exit_info:
        main()
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return int(exit_info.value.code or 0), err


CASES = {
    "train --out under a file": (
        "train --dataset {table.csv} --out {a_file}/m.skops --model interp",
        "is not a folder",
    ),
    "train --out in /proc": ("train --dataset {table.csv} --out /proc/m.skops", "/proc"),
    "train --out a folder": ("train --dataset {table.csv} --out {a_folder}", "is a folder"),
    "train --out a pickle name": (
        "train --dataset {table.csv} --out {a_folder}/m.joblib",
        ".skops",
    ),
    "train --seed huge": (
        "train --dataset {table.csv} --out {a_folder}/m.skops --seed " + HUGE,
        "--seed",
    ),
    "train --jobs huge": (
        "train --dataset {table.csv} --out {a_folder}/m.skops --jobs " + HUGE,
        "--jobs",
    ),
    "train broken table": (
        "train --dataset {garbage.parquet} --out {a_folder}/m.skops",
        "cannot read",
    ),
    "train broken db": (
        "train --dataset {table.csv} --out {a_folder}/m.skops --db {garbage.sqlite}",
        "garbage.sqlite",
    ),
    "train broken scenario": (
        "train --dataset {table.csv} --out {a_folder}/m.skops --scenario {broken.toml}",
        "malformed TOML",
    ),
    "dataset --out under a file": (
        "dataset --db {fake.sqlite} --out {a_file}/t.csv",
        "is not a folder",
    ),
    "dataset --out in /proc": ("dataset --db {fake.sqlite} --out /proc/t.csv", "/proc"),
    "dataset --out a folder": ("dataset --db {fake.sqlite} --out {a_folder}", "is a folder"),
    "dataset --top-k huge": (
        "dataset --db {fake.sqlite} --out {a_folder}/t.csv --top-k " + HUGE,
        "--top-k",
    ),
    "dataset broken db": ("dataset --db {garbage.sqlite} --out {a_folder}/t.csv", "garbage.sqlite"),
    "predict --r-o huge": ("predict --model {gains.skops} --r-o 1e999", "--r-o"),
    "predict truncated model": ("predict --model {truncated.skops} --r-o 0.2", "not a readable"),
    "predict broken scenario": (
        "predict --model {gains.skops} --r-o 0.2 --scenario {broken.toml}",
        "malformed TOML",
    ),
    "validate --jobs huge": (
        "validate --model {gains.skops} --db {fake.sqlite} --jobs " + HUGE,
        "--jobs",
    ),
    "validate broken radii": (
        "validate --model {gains.skops} --db {fake.sqlite} --radii 0.1,,x",
        "radius",
    ),
    "validate broken db": (
        "validate --model {gains.skops} --db {garbage.sqlite}",
        "garbage.sqlite",
    ),
    "validate truncated model": (
        "validate --model {truncated.skops} --db {fake.sqlite}",
        "not a readable",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_one_line_exit_2_and_changes_nothing(
    case: str, inputs: dict[str, Path], monkeypatch, capsys
):
    command, expected = CASES[case]
    folder = inputs["table.csv"].parent
    argv = [
        re.sub(r"\{([^}]+)\}", lambda m: str(inputs[m.group(1)]), part) for part in command.split()
    ]
    before = _snapshot(folder)
    code, err = _run_main(argv, monkeypatch, capsys)
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("cbfsweep: error:"), err
    assert expected in err[0], err[0]
    assert _snapshot(folder) == before
