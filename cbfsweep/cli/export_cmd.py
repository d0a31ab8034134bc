"""``cbfsweep export-model | export-gains``: gains that leave the tool (docs/export.md).

export-model → a model file as JSON (its exact numbers) or ONNX (a graph onnxruntime runs);
export-gains → one gain pair and the filter's geometry as a small JSON file for a controller.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import typer

from ..core.config import load_scenario
from ..exceptions import ConfigError
from .common import (
    check_output_path,
    cli_errors,
    configure_logging,
    console,
    print_json,
    strict_float,
    write_atomically,
)
from .options import JsonOption, VerboseOption

#: This module's commands, merged into the root ``cbfsweep`` app (no group name).
app = typer.Typer()


def _check_format(fmt: str, dtype: str | None, suffixes: Mapping[str, str]) -> str:
    """The ONNX element type (``float64`` by default), after refusing a bad combination."""
    if fmt not in suffixes:
        raise ConfigError(f"--format must be one of {', '.join(suffixes)}, got {fmt!r}")
    if dtype is not None and fmt != "onnx":
        raise ConfigError(f"--dtype is for --format onnx only, got --format {fmt}")
    return dtype or "float64"


@app.command("export-model")
def export_model(
    model_path: Annotated[Path, typer.Option("--model", help="Model file (cbfsweep train).")],
    fmt: Annotated[str, typer.Option("--format", help="onnx or json.")],
    out: Annotated[Path, typer.Option("--out", help="File to write (.onnx or .json).")],
    dtype: Annotated[
        str | None,
        typer.Option(
            "--dtype", help="ONNX element type: float64 (default) or float32 (not for gp)."
        ),
    ] = None,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Write a gain model as JSON (its exact numbers) or ONNX, with its valid ranges.

    Both give the gains clipped to the model's gain range and flag every feature outside its
    trained range, as predict does.
    """
    configure_logging(verbose)
    with cli_errors():
        from ..pipeline.export_model import (
            EXPORT_SUFFIXES,
            check_onnx_export,
            json_text,
            model_onnx,
        )
        from ..pipeline.surrogate import GainModel

        element = _check_format(fmt, dtype, EXPORT_SUFFIXES)
        check_output_path(out, (EXPORT_SUFFIXES[fmt],), option="--out")

        gain_model = GainModel.load(model_path)
        if fmt == "onnx":
            check_onnx_export(gain_model, element)
            content = model_onnx(gain_model, element)
            write_atomically(out, lambda tmp: tmp.write_bytes(content), option="--out")
        else:
            text = json_text(gain_model)
            write_atomically(out, lambda tmp: tmp.write_text(text), option="--out")
    meta = gain_model.metadata
    payload: dict[str, Any] = {
        "out": str(out),
        "format": fmt,
        "dtype": element if fmt == "onnx" else None,
        "kind": meta.kind,
        "features": list(meta.features),
        "valid_ranges": [list(meta.ranges[name]) for name in meta.features],
        "gain_range": list(meta.gain_range),
        "scenario_hash": meta.scenario_hash or None,
    }
    if json_out:
        print_json(payload)
        return
    ranges = "; ".join(
        f"{name} ∈ [{lo:g}, {hi:g}]{' m' if name == 'r_o' else ''}"
        for name, (lo, hi) in meta.ranges.items()
    )
    what = f"ONNX ({element})" if fmt == "onnx" else "JSON"
    console.print(
        f"wrote {out}: the {meta.kind} model as {what}; valid for {ranges}; gains clipped to "
        f"[{meta.gain_range[0]:g}, {meta.gain_range[1]:g}]"
    )
    if meta.scenario_hash:
        console.print(f"trained for scenario {meta.scenario_hash}")


@app.command("export-gains")
def export_gains(
    k1: Annotated[float, typer.Option("--k1", parser=strict_float, help="κ1 [1/s²], > 0.")],
    k2: Annotated[float, typer.Option("--k2", parser=strict_float, help="κ2 [1/s], > 0.")],
    out: Annotated[Path, typer.Option("--out", help="File to write (.json).")],
    scenario: Annotated[
        Path | None,
        typer.Option("--scenario", help="TOML file whose [scenario] overrides defaults."),
    ] = None,
    json_out: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Write one gain pair with the filter's geometry (r_pad, r_ee, frame, protected spheres).

    A small JSON file for a controller: the gains, the barrier's padding and spheres, the
    locked joints and the scenario's hash.
    """
    configure_logging(verbose)
    with cli_errors({"k1": "--k1", "k2": "--k2"}):
        from ..pipeline.gain_file import GAINS_SUFFIXES, gain_file

        check_output_path(out, GAINS_SUFFIXES, option="--out")
        scenario_obj = load_scenario(scenario)
        gains = gain_file(k1, k2, scenario_obj)
        text = gains.text()
        write_atomically(out, lambda tmp: tmp.write_text(text), option="--out")
    if json_out:
        print_json({"out": str(out), **gains.as_dict()})
        return
    spheres = len(gains.bodies)
    console.print(
        f"wrote {out}: κ1 = {gains.k1:g}, κ2 = {gains.k2:g}, r_pad = {gains.r_pad:g} m, "
        f"r_ee = {gains.r_ee:g} m at {gains.frame}, {spheres} protected "
        f"{'sphere' if spheres == 1 else 'spheres'}, scenario {gains.scenario_hash}"
    )
