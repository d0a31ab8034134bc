"""export-model and export-gains: the exports compute what predict computes, flags included.

The numpy evaluator and the onnxruntime call are the code of docs/export.md, run here, so the
page cannot drift from the files. The models are fitted on synthetic tables (no sweep): the
single-radius table of test_surrogate and the family table of test_model_features, with a
narrow gain range so that some predictions are clipped, and query grids that reach outside
the trained ranges.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from precision import ACROSS_CPUS
from test_model_features import _family_table
from test_surrogate import _table

from cbfsweep.cli import main
from cbfsweep.core.config import Scenario, load_scenario, scenario_hash
from cbfsweep.exceptions import ConfigError, ModelError
from cbfsweep.pipeline.export_model import model_json, model_onnx
from cbfsweep.pipeline.gain_file import gain_file, read_gain_file
from cbfsweep.pipeline.surrogate import (
    MODEL_KINDS,
    FitSettings,
    GainModel,
    GainPrediction,
    fit_model,
)

onnxruntime = pytest.importorskip("onnxruntime")

DOC = Path(__file__).resolve().parent.parent / "docs" / "export.md"
DATA = Path(__file__).resolve().parent / "data"
#: Relative tolerance of a float32 graph: 32 float32 ulps (2⁻²³ each).
FLOAT32 = 32 * 2.0**-23
#: The gain range the models clip to: narrow, so part of every grid is clipped.
GAIN_RANGE = (14.0, 40.0)
#: r_o [m] of the queries: the single-radius table is trained on [0.05, 0.6], the family on
#: [0.1, 0.4]; both grids reach outside on each side.
RADII = np.linspace(0.01, 0.9, 37)
PHASES = (0.2, 0.3, 0.45, 0.7, 0.8)
T_MOVES = (7.0, 9.5, 12.0, 13.0)


def _doc_code() -> dict[str, Any]:
    """The namespace of docs/export.md's python blocks, run in order."""
    namespace: dict[str, Any] = {}
    blocks = re.findall(r"^```python\n(.*?)^```", DOC.read_text(), flags=re.S | re.M)
    assert len(blocks) == 2, "docs/export.md: the evaluator and the onnxruntime call"
    for block in blocks:
        exec(compile(block, str(DOC), "exec"), namespace)
    return namespace


DOC_CODE = _doc_code()


#: (kind, target space, table): every kind on both tables in linear targets, and in log targets
#: (their exponential) every kind but the family gp (the slowest fit, and the same graph).
MODEL_KEYS = [
    (kind, space, name)
    for kind in MODEL_KINDS
    for space in ("linear", "log")
    for name in ("single", "family")
    if (kind, space, name) != ("gp", "log", "family")
]


@pytest.fixture(scope="module")
def models() -> dict[tuple[str, str, str], GainModel]:
    """The models of :data:`MODEL_KEYS`; the family table keeps its two best ranks (72 rows)."""
    family = _family_table()
    tables = {"single": _table(), "family": family[family["rank"] <= 2]}
    return {
        (kind, space, name): fit_model(
            tables[name], FitSettings(kind, seed=2, target_space=space), gain_range=GAIN_RANGE
        )
        for kind, space, name in MODEL_KEYS
    }


def _grid(model: GainModel) -> np.ndarray:
    """Query inputs (n, d) in the model's feature order."""
    if len(model.features) == 1:
        return RADII[:, None]
    mesh = np.meshgrid(RADII[::3], PHASES, T_MOVES, indexing="ij")
    return np.stack([axis.ravel() for axis in mesh], axis=1)


def _predictions(model: GainModel, X: np.ndarray) -> list[GainPrediction]:
    names = model.features[1:]
    return [model.predict(float(x[0]), dict(zip(names, map(float, x[1:]), strict=True))) for x in X]


def _predicted(model: GainModel, X: np.ndarray) -> dict[str, np.ndarray]:
    """predict's gains, raw gains, clipped and out-of-range flags at every row of X."""
    found = _predictions(model, X)
    return {
        "gains": np.array([[p.k1, p.k2] for p in found]),
        "raw": np.array([[p.raw_k1, p.raw_k2] for p in found]),
        "clipped": np.array([[name in p.clipped for name in ("k1", "k2")] for p in found]),
        "outside": np.array([[n in p.out_of_range for n in model.features] for p in found]),
    }


@pytest.fixture(scope="module")
def expected(models) -> dict[tuple[str, str, str], dict[str, np.ndarray]]:
    """:func:`_predicted` on each model's grid."""
    return {key: _predicted(model, _grid(model)) for key, model in models.items()}


def _write_onnx(model: GainModel, folder: Path, dtype: str) -> str:
    path = folder / f"model-{dtype}.onnx"
    path.write_bytes(model_onnx(model, dtype))
    return str(path)


def test_every_grid_has_clipped_and_out_of_range_points(expected):
    """The comparisons below see both flags set and unset (else they could not fail)."""
    for key in MODEL_KEYS:
        want = expected[key]
        assert want["clipped"].any() and not want["clipped"].all(), key
        assert want["outside"].any() and not want["outside"].all(), key


def _rounding(document: dict[str, Any], X: np.ndarray) -> np.ndarray:
    """Bound on the rounding of a gp's raw gains (n, 2); zeros for the other kinds.

    The mean sums k_i(z) α_i over the n training points with weights α large and of both
    signs, so two correct evaluations in other orders differ by up to n ε Σ_i |k_i α_i|
    (Higham's bound of a sum), times y_std, through the target scaling (and exp for log
    targets) — not by 1e-12 of the result.
    """
    if document["kind"] != "gp":
        return np.zeros((len(X), 2))
    g, s, t = document["gp"], document["input_scaler"], document["target_scaler"]
    z = (X - np.array(s["mean"])) / np.array(s["scale"])
    ls, x_train = np.array(g["length_scale"]), np.array(g["x_train"])
    d2 = ((z[:, None, :] / ls - x_train[None, :, :] / ls) ** 2).sum(axis=2)
    magnitude = (g["constant"] * np.exp(-0.5 * d2)) @ np.abs(np.array(g["alpha"]))
    bound = len(x_train) * np.finfo(float).eps * magnitude * np.array(g["y_std"])
    return bound / np.array(t["scale"])


def _assert_close(got, want, rtol: float, bound: np.ndarray, log_targets: bool) -> None:
    """|got − want| ≤ rtol |want| + the rounding bound (relative to the gains for log)."""
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    allowed = rtol * np.abs(want) + (bound * np.abs(want) if log_targets else bound)
    excess = np.abs(got - want) - allowed
    assert (excess <= 0).all(), f"max excess {excess.max():.3g}, at {np.argmax(excess)}"


@pytest.mark.parametrize("key", MODEL_KEYS, ids="-".join)
def test_the_json_evaluator_of_the_docs_matches_predict(models, expected, key, tmp_path: Path):
    model = models[key]
    path = tmp_path / "gains.json"
    path.write_text(json.dumps(model_json(model)))
    document = json.loads(path.read_text())
    X = _grid(model)
    want = expected[key]
    got = [DOC_CODE["gains"](document, x) for x in X]
    bound, log_targets = _rounding(document, X), key[1] == "log"
    _assert_close([g[0] for g in got], want["gains"], ACROSS_CPUS, bound, log_targets)
    _assert_close([g[1] for g in got], want["raw"], ACROSS_CPUS, bound, log_targets)
    outside = [[name in g[2] for name in model.features] for g in got]
    np.testing.assert_array_equal(outside, want["outside"])
    assert document["features"] == list(model.features)
    assert document["scenario_hash"] is None and document["scenario"] is None


@pytest.mark.parametrize("key", MODEL_KEYS, ids="-".join)
def test_the_onnx_graph_matches_predict_in_float64(models, expected, key, tmp_path: Path):
    model = models[key]
    X = _grid(model)
    want = expected[key]
    gains, raw, clipped, outside, names = DOC_CODE["onnx_gains"](
        _write_onnx(model, tmp_path, "float64"), X
    )
    assert names == list(model.features)
    assert gains.dtype == np.float64 and gains.shape == (len(X), 2)
    bound, log_targets = _rounding(model_json(model), X), key[1] == "log"
    _assert_close(gains, want["gains"], ACROSS_CPUS, bound, log_targets)
    _assert_close(raw, want["raw"], ACROSS_CPUS, bound, log_targets)
    np.testing.assert_array_equal(clipped, want["clipped"])
    np.testing.assert_array_equal(outside, want["outside"])


@pytest.mark.parametrize("key", [k for k in MODEL_KEYS if k[0] != "gp"], ids="-".join)
def test_the_onnx_graph_matches_predict_in_float32(models, expected, key, tmp_path: Path):
    model = models[key]
    X = _grid(model)
    want = expected[key]
    gains, raw, clipped, outside, _ = DOC_CODE["onnx_gains"](
        _write_onnx(model, tmp_path, "float32"), X
    )
    assert gains.dtype == np.float32
    np.testing.assert_allclose(gains, want["gains"], rtol=FLOAT32, atol=0)
    np.testing.assert_allclose(raw, want["raw"], rtol=FLOAT32, atol=0)
    np.testing.assert_array_equal(outside, want["outside"])
    margin = np.abs(want["raw"] - np.clip(want["raw"], *GAIN_RANGE)) > FLOAT32 * GAIN_RANGE[1]
    near = ~margin & want["clipped"]  # within float32 rounding of a bound: either flag is right
    np.testing.assert_array_equal(clipped[~near], want["clipped"][~near])


@pytest.mark.parametrize("kind", ["mlp", "interp"])
def test_a_version_2_model_file_exports(kind: str, tmp_path: Path):
    """A file of r_o alone without feature ranges (cbfsweep c18b811): its trained radii give
    the valid range, as they do for predict."""
    model = GainModel.load(DATA / f"old_model_{kind}.skops")
    document = json.loads(json.dumps(model_json(model)))
    assert document["valid_ranges"] == [[0.1, 0.4]]
    X = RADII[:, None]
    want = _predicted(model, X)
    got = [DOC_CODE["gains"](document, x) for x in X]
    np.testing.assert_allclose([g[0] for g in got], want["gains"], rtol=ACROSS_CPUS, atol=0)
    assert [bool(g[2]) for g in got] == list(want["outside"][:, 0])
    gains, *_ = DOC_CODE["onnx_gains"](_write_onnx(model, tmp_path, "float64"), X)
    np.testing.assert_allclose(gains, want["gains"], rtol=ACROSS_CPUS, atol=0)


def test_a_gp_in_float32_is_refused(models):
    with pytest.raises(ModelError, match="float64"):
        model_onnx(models["gp", "linear", "family"], "float32")


def test_the_exports_record_the_scenario_the_model_was_trained_for(tmp_path: Path):
    scenario = Scenario(t_move=9.0, t_end=11.0)
    model = fit_model(_table(), FitSettings("mlp", seed=1), scenario=scenario)
    document = model_json(model)
    assert document["scenario_hash"] == scenario_hash(scenario)
    assert document["scenario"] == scenario.as_dict()
    assert document["metadata"]["dataset_sha256"] == model.metadata.dataset_sha256
    session = onnxruntime.InferenceSession(model_onnx(model), providers=["CPUExecutionProvider"])
    info = json.loads(session.get_modelmeta().custom_metadata_map["cbfsweep"])
    assert info["scenario_hash"] == scenario_hash(scenario)
    assert info["valid_ranges"] == [[0.05, 0.6]]


# --- the command line ----------------------------------------------------------------------


def _run_main(argv: list[str], monkeypatch, capsys) -> tuple[int, str, list[str]]:
    monkeypatch.setattr(sys, "argv", ["cbfsweep", *argv])
    with pytest.raises(SystemExit) as exit_info:
        main()
    captured = capsys.readouterr()
    err = [line for line in captured.err.splitlines() if line.strip()]
    return int(exit_info.value.code or 0), captured.out, err


def _snapshot(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with an mlp and a gp model file, a table that is no model and a folder."""
    folder = tmp_path_factory.mktemp("inputs")
    fit_model(_table(), FitSettings("mlp", seed=1)).save(folder / "gains.skops")
    fit_model(_table(), FitSettings("gp", seed=1)).save(folder / "gp.skops")
    (folder / "table.csv").write_text("r_o,k1\n0.1,2\n")
    (folder / "folder.json").mkdir()
    return folder


@pytest.mark.parametrize("fmt", ["json", "onnx"])
def test_export_model_writes_what_the_library_gives(
    inputs, fmt, tmp_path: Path, monkeypatch, capsys
):
    model_file = inputs / "gains.skops"
    out = tmp_path / f"gains.{fmt}"
    args = ["export-model", "--model", str(model_file), "--format", fmt, "--out", str(out)]
    code, stdout, err = _run_main([*args, "--json"], monkeypatch, capsys)
    assert code == 0 and not err, err
    model = GainModel.load(model_file)
    if fmt == "json":
        assert json.loads(out.read_text()) == model_json(model)
    else:
        assert out.read_bytes() == model_onnx(model)
    summary = json.loads(stdout)
    assert summary["kind"] == "mlp" and summary["features"] == ["r_o"]
    assert summary["dtype"] == ("float64" if fmt == "onnx" else None)


BAD_EXPORTS = {
    "missing model": (["--model", "{dir}/none.skops", "--format", "json"], "no such model"),
    "not a model": (["--model", "{dir}/table.csv", "--format", "json"], "not a readable"),
    "unknown format": (["--format", "yaml"], "--format must be one of onnx, json"),
    "suffix of another format": (["--format", "onnx", "--out", "{dir}/x.json"], "end in .onnx"),
    "dtype for json": (["--format", "json", "--dtype", "float32"], "--dtype is for"),
    "unknown dtype": (["--format", "onnx", "--dtype", "int8"], "float64, float32"),
    "unwritable out": (["--format", "json", "--out", "/proc/gains.json"], "cannot write"),
    "out is a folder": (["--format", "json", "--out", "{dir}/folder.json"], "is a folder"),
    "gp in float32": (
        ["--model", "{dir}/gp.skops", "--format", "onnx", "--dtype", "float32"],
        "float64",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_EXPORTS))
def test_bad_export_model_input_is_one_line_and_writes_nothing(case, inputs, monkeypatch, capsys):
    folder = inputs
    given, message = BAD_EXPORTS[case]
    defaults = {"--model": str(folder / "gains.skops"), "--out": str(folder / "out.onnx")}
    options = dict(zip(given[::2], given[1::2], strict=True))
    if options.get("--format") == "json" and "--out" not in options:
        defaults["--out"] = str(folder / "out.json")
    argv = ["export-model"]
    for name, value in {**defaults, **options}.items():
        argv += [name, value.format(dir=folder)]
    before = _snapshot(folder)
    code, _, err = _run_main(argv, monkeypatch, capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("cbfsweep: error:"), err
    assert message in err[0], err
    assert _snapshot(folder) == before


def test_an_onnx_export_without_the_extra_says_what_to_install(inputs, monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "skl2onnx" else real(name, *a)
    )
    before = _snapshot(inputs)
    argv = ["export-model", "--model", str(inputs / "gains.skops"), "--format", "onnx"]
    code, _, err = _run_main([*argv, "--out", str(inputs / "g.onnx")], monkeypatch, capsys)
    assert code == 2 and len(err) == 1 and "pip install 'cbfsweep[export]'" in err[0], err
    assert _snapshot(inputs) == before


def test_export_gains_round_trips_its_values(tmp_path: Path, monkeypatch, capsys):
    toml = tmp_path / "arm.toml"
    toml.write_text('[scenario]\nrobot = "ur5"\nbodies = "arm"\nr_pad = 0.03\nr_ee = 0.07\n')
    out = tmp_path / "gains.json"
    argv = ["export-gains", "--k1", "23.5", "--k2", "7.25", "--scenario", str(toml)]
    code, _, err = _run_main([*argv, "--out", str(out)], monkeypatch, capsys)
    assert code == 0 and not err, err
    scenario = load_scenario(toml)
    read = read_gain_file(out)
    assert read == gain_file(23.5, 7.25, scenario)
    assert (read.k1, read.k2, read.r_pad, read.r_ee) == (23.5, 7.25, 0.03, 0.07)
    assert read.frame == scenario.frame and read.robot == "ur5"
    assert read.scenario_hash == scenario_hash(scenario)
    assert read.bodies[0] == {"frame": "tool0", "offset": [0.0, 0.0, 0.0], "radius": 0.07}
    assert len(read.bodies) > 1  # the UR5's builtin arm spheres follow the end effector's
    assert out.read_text() == read.text()


def test_export_gains_of_the_default_scenario_is_the_file_the_docs_show(tmp_path: Path):
    gains = gain_file(20.0, 10.0, Scenario())
    path = tmp_path / "g.json"
    path.write_text(gains.text())
    values = json.loads(path.read_text())
    assert values["k1"] == 20.0 and values["k2"] == 10.0
    assert (values["r_pad"], values["r_ee"], values["frame"]) == (0.05, 0.1, "tool0")
    assert values["bodies"] == [{"frame": "tool0", "offset": [0.0, 0.0, 0.0], "radius": 0.1}]
    assert values["locked_joints"] == ["wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
    assert values["scenario_hash"] == scenario_hash(Scenario())
    assert read_gain_file(path) == gains
    shown = re.findall(r"^```json\n(.*?)^```", DOC.read_text(), flags=re.S | re.M)
    assert [json.loads(block) for block in shown] == [values]


def test_export_gains_refuses_a_scenario_its_robot_cannot_run(tmp_path: Path):
    with pytest.raises(ConfigError, match="frame 'no_such_frame' is not in"):
        gain_file(20.0, 10.0, Scenario(frame="no_such_frame"))
    with pytest.raises(ConfigError, match="locked_joints: nope"):
        gain_file(20.0, 10.0, Scenario(locked_joints=("nope",)))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--k1", "0", "--k2", "1", "--out", "{dir}/g.json"], "--k1 must be finite and > 0"),
        (["--k1", "1", "--k2", "-3", "--out", "{dir}/g.json"], "--k2 must be finite and > 0"),
        (["--k1", "1", "--k2", "1", "--out", "{dir}/g.yaml"], "end in .json"),
        (["--k1", "1", "--k2", "1", "--out", "/proc/g.json"], "cannot write"),
        (
            ["--k1", "1", "--k2", "1", "--out", "{dir}/g.json", "--scenario", "{dir}/no.toml"],
            "no.toml",
        ),
    ],
)
def test_bad_export_gains_input_is_one_line_and_writes_nothing(
    argv, message, tmp_path: Path, monkeypatch, capsys
):
    before = _snapshot(tmp_path)
    words = [word.format(dir=tmp_path) for word in argv]
    code, _, err = _run_main(["export-gains", *words], monkeypatch, capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("cbfsweep: error:"), err
    assert message in err[0], err
    assert _snapshot(tmp_path) == before
