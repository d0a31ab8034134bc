"""A model file cannot run code: pickles and files naming untrusted types are refused unread."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import skops.io as sio
from model_armed import PickleBomb, StateBomb
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.exceptions import ModelError
from cbfsweep.pipeline.surrogate import MODEL_FORMAT, MODEL_FORMAT_VERSION, GainModel

runner = CliRunner()


def _one_error_line(result) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("cbfsweep: error:"), result.stderr
    return lines[0]


@pytest.mark.parametrize("name", ["gains.joblib", "gains.skops", "gains.pkl", "gains"])
def test_a_pickle_is_refused_without_being_unpickled(tmp_path: Path, name: str):
    marker = tmp_path / "pwned"
    armed = pickle.dumps(PickleBomb(marker))
    path = tmp_path / name
    path.write_bytes(armed)
    with pytest.raises(ModelError, match="pickle model files are not loaded because they can"):
        GainModel.load(path)
    line = _one_error_line(runner.invoke(app, ["predict", "--model", str(path), "--r-o", "0.2"]))
    assert "retrain with cbfsweep train" in line
    assert not marker.exists()
    pickle.loads(armed)  # the file was armed: unpickling it does run its code
    assert marker.exists()


def test_a_skops_file_with_an_untrusted_type_is_refused_unbuilt(tmp_path: Path):
    marker = tmp_path / "pwned"
    path = tmp_path / "gains.skops"
    payload = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "estimator": StateBomb(str(marker)),
        "metadata": "{}",
    }
    sio.dump(payload, path)
    assert not marker.exists()
    with pytest.raises(ModelError, match=r"not trusted.*model_armed\.StateBomb"):
        GainModel.load(path)
    line = _one_error_line(
        runner.invoke(app, ["validate", "--model", str(path), "--db", str(tmp_path / "x")])
    )
    assert "StateBomb" in line
    assert not marker.exists()
    sio.load(path, trusted=sio.get_untrusted_types(file=path))  # trusting it runs its code
    assert marker.exists()
