"""A gain model in formats other programs read: a JSON document of its numbers, an ONNX graph.

Both evaluate what :meth:`GainModel.predict` evaluates, with the same flags:

    z   = (x − mean) / scale                        the input scaler, x of shape (d,)
    u   = f(z)                                      the model, shape (2,) in the scaled target
    raw = (u − min_t) / scale_t                     the target scaler's inverse ([0, 1] → κ)
    raw = exp(raw)                                  only for ``target_space = "log"``
    κ   = clip(raw, κ_min, κ_max)                   the grid's gain range
    out_of_range_i = not (lo_i ≤ x_i ≤ hi_i)        the trained range of every feature

with f the tanh network (``mlp``: h ← tanh(h W_l + b_l) for the hidden layers, then the
linear output layer), the Gaussian process's mean (``gp``: y_std · (k(z) · α) + y_mean with
k_i(z) = c · exp(−½ |z/ℓ − X_i/ℓ|²), X the standardised training inputs) or the baseline
(``interp``: ``np.interp`` over its knots for one feature; the gains of the nearest knot in
the standardised features for several). docs/export.md gives a numpy evaluator of the JSON
and the onnxruntime call.

The JSON (:func:`model_json`) holds every number exactly (a float's shortest repr reads back
as the same double), with the features in order, their valid ranges, the gain range and
the model file's metadata, the scenario of the training runs included.

The ONNX graph (:func:`model_onnx`) is scikit-learn's pipeline (scaler and model) converted
by skl2onnx, followed by the target scaler's inverse, the clip and the range check written as
ONNX nodes (skl2onnx does not convert ``TransformedTargetRegressor``). The baseline
``interp`` is not an estimator skl2onnx knows: its graph is written here
(:func:`_interp_nodes`). Input ``features`` (n, d); outputs ``gains`` (n, 2) clipped,
``raw_gains`` (n, 2), ``clipped`` (n, 2) bool and ``out_of_range`` (n, d) bool. A ``gp`` in
float32 loses four digits in k(z) · α (the weights α are large and of both signs), so it is
refused.
"""

from __future__ import annotations

import importlib.util
import json
import math
from typing import Any

import numpy as np

from ..exceptions import ConfigError, ModelError
from .surrogate import GainModel

#: Formats a model exports to, and the suffix of each one's file.
EXPORT_SUFFIXES = {"onnx": ".onnx", "json": ".json"}
#: Element types of an ONNX export's tensors.
ONNX_DTYPES = ("float64", "float32")
#: The JSON document's ``format`` and ``format_version``.
JSON_FORMAT = "cbfsweep-gain-model-json"
JSON_FORMAT_VERSION = 1
#: ONNX operator set of the graph (onnxruntime ≥ 1.12 runs it).
ONNX_OPSET = 17
#: The ONNX graph's input and outputs, in order.
ONNX_INPUT = "features"
ONNX_OUTPUTS = ("gains", "raw_gains", "clipped", "out_of_range")
#: Key of the ONNX model's metadata property holding :func:`model_summary` as JSON.
ONNX_METADATA_KEY = "cbfsweep"


def _floats(values: Any) -> Any:
    """An array as nested lists of Python floats (exact in JSON)."""
    return np.asarray(values, dtype=float).tolist()


def _plain(value: Any) -> Any:
    """JSON-able without NaN or infinity (they become null; RFC 8259 has neither)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item"):
        return _plain(value.item())
    return value


def _parts(model: GainModel) -> tuple[Any, Any, Any]:
    """(input scaler, fitted model, target scaler) of the model's estimator.

    Raises:
        ModelError: The estimator is not the pipeline :func:`build_estimator` builds.
    """
    estimator = model.estimator
    try:
        steps = estimator.regressor_.named_steps
        scaler, inner = steps["scale"], steps["model"]
        unit = estimator.transformer_.named_steps["unit"]
        fitted = all(hasattr(scaler, a) for a in ("mean_", "scale_")) and hasattr(unit, "min_")
    except (AttributeError, KeyError):
        fitted = False
    if not fitted:
        raise ModelError(
            "the model's estimator is not cbfsweep's scaler-model-target pipeline, so it "
            "cannot be exported"
        )
    return scaler, inner, unit


def _mlp_block(inner: Any) -> dict[str, Any]:
    """The network's layers: ``weights`` (inputs × outputs each), ``biases``, tanh hidden."""
    if inner.activation != "tanh" or inner.out_activation_ != "identity":
        raise ModelError(
            f"an mlp with {inner.activation} hidden units and {inner.out_activation_} output "
            "cannot be exported (cbfsweep's network is tanh, linear output)"
        )
    return {
        "activation": "tanh",
        "weights": [_floats(w) for w in inner.coefs_],
        "biases": [_floats(b) for b in inner.intercepts_],
    }


def _gp_kernel(inner: Any) -> tuple[float, Any, float]:
    """(c, ℓ, noise) of the fitted kernel c · RBF(ℓ) + White(noise).

    Raises:
        ModelError: Another kernel.
    """
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Product, Sum, WhiteKernel

    kernel = inner.kernel_
    if not (
        isinstance(kernel, Sum)
        and isinstance(kernel.k1, Product)
        and isinstance(kernel.k1.k1, ConstantKernel)
        and isinstance(kernel.k1.k2, RBF)
        and isinstance(kernel.k2, WhiteKernel)
    ):
        raise ModelError(f"a gp with the kernel {kernel} cannot be exported (c · RBF + White)")
    constant = float(kernel.k1.k1.constant_value)
    return constant, kernel.k1.k2.length_scale, float(kernel.k2.noise_level)


def _gp_block(inner: Any, d: int) -> dict[str, Any]:
    """The GP's kernel parameters, standardised training inputs X (n, d), weights α (n, 2),
    the target normalisation and the Cholesky factor L (n, n) of the training kernel."""
    constant, length_scale, noise = _gp_kernel(inner)
    return {
        "kernel": "constant * RBF + white",
        "constant": constant,
        "length_scale": _floats(np.broadcast_to(np.asarray(length_scale, dtype=float), (d,))),
        "noise_level": noise,
        "x_train": _floats(inner.X_train_),
        "alpha": _floats(inner.alpha_),
        "y_mean": _floats(np.broadcast_to(inner._y_train_mean, (2,))),
        "y_std": _floats(np.broadcast_to(inner._y_train_std, (2,))),
        "cholesky": _floats(inner.L_),
    }


def _interp_block(inner: Any) -> dict[str, Any]:
    """The baseline's standardised ``knots`` (m, d) and their scaled ``gains`` (m, 2)."""
    knots = inner.x_.reshape(-1, 1) if inner.n_features_in_ == 1 else inner.points_
    return {"knots": _floats(knots), "gains": _floats(inner.y_)}


def model_summary(model: GainModel) -> dict[str, Any]:
    """What a reader needs besides the numbers: features, ranges, gains, scenario, metadata."""
    meta = model.metadata
    return {
        "kind": meta.kind,
        "features": list(meta.features),
        "valid_ranges": [list(meta.ranges[name]) for name in meta.features],
        "targets": list(meta.targets),
        "gain_range": list(meta.gain_range),
        "target_space": meta.target_space,
        "scenario_hash": meta.scenario_hash or None,
        "scenario": meta.scenario,
        "metadata": _plain(meta.as_dict()),
    }


def model_json(model: GainModel) -> dict[str, Any]:
    """The model as one JSON document (module docstring; docs/export.md has its fields).

    Raises:
        ModelError: The estimator is not one that :func:`build_estimator` builds.
    """
    scaler, inner, unit = _parts(model)
    d = len(model.features)
    if model.kind == "mlp":
        block = _mlp_block(inner)
    elif model.kind == "gp":
        block = _gp_block(inner, d)
    else:
        block = _interp_block(inner)
    return _plain(
        {
            "format": JSON_FORMAT,
            "format_version": JSON_FORMAT_VERSION,
            **model_summary(model),
            "input_scaler": {"mean": _floats(scaler.mean_), "scale": _floats(scaler.scale_)},
            "target_scaler": {"min": _floats(unit.min_), "scale": _floats(unit.scale_)},
            model.kind: block,
        }
    )


def json_text(model: GainModel) -> str:
    """:func:`model_json` as text (strict JSON: no NaN), one trailing newline."""
    return json.dumps(model_json(model), allow_nan=False) + "\n"


def check_onnx_export(model: GainModel, dtype: str) -> None:
    """Refuse, before anything is converted, what :func:`model_onnx` cannot export.

    Raises:
        ConfigError: ``dtype`` is not one of :data:`ONNX_DTYPES`.
        ModelError: skl2onnx or onnx is not installed; a ``gp`` in float32 (module
            docstring).
    """
    if dtype not in ONNX_DTYPES:
        raise ConfigError(
            f"the ONNX element type must be one of {', '.join(ONNX_DTYPES)}, got {dtype!r}"
        )
    missing = [name for name in ("skl2onnx", "onnx") if importlib.util.find_spec(name) is None]
    if missing:
        raise ModelError(
            f"an ONNX export needs {' and '.join(missing)}, not installed: "
            "pip install 'cbfsweep[export]'"
        )
    if model.kind == "gp" and dtype == "float32":
        raise ModelError(
            "a gp model in float32 loses about four digits in its mean k(z)·α (large weights "
            "of both signs): export it in float64"
        )


def _tail_nodes(model: GainModel, predicted: str, dtype: str) -> tuple[list[Any], list[Any]]:
    """(nodes, initialisers) from the pipeline's output ``predicted`` to the outputs."""
    from onnx import helper, numpy_helper

    _, _, unit = _parts(model)
    np_type = np.float64 if dtype == "float64" else np.float32
    lo, hi = model.metadata.gain_range
    ranges = np.array([model.metadata.ranges[name] for name in model.features], dtype=np_type)
    constants = {
        "cbf_shape": np.array([-1, 2], dtype=np.int64),
        "cbf_t_min": np.asarray(unit.min_, dtype=np_type),
        "cbf_t_scale": np.asarray(unit.scale_, dtype=np_type),
        "cbf_k_min": np.array(lo, dtype=np_type),
        "cbf_k_max": np.array(hi, dtype=np_type),
        "cbf_x_lo": ranges[:, 0],
        "cbf_x_hi": ranges[:, 1],
    }
    scaled = "raw_gains" if model.metadata.target_space == "linear" else "cbf_log_gains"
    nodes = [
        helper.make_node("Reshape", [predicted, "cbf_shape"], ["cbf_u"]),
        helper.make_node("Sub", ["cbf_u", "cbf_t_min"], ["cbf_shifted"]),
        helper.make_node("Div", ["cbf_shifted", "cbf_t_scale"], [scaled]),
    ]
    if scaled != "raw_gains":
        nodes.append(helper.make_node("Exp", [scaled], ["raw_gains"]))
    nodes += [
        helper.make_node("Clip", ["raw_gains", "cbf_k_min", "cbf_k_max"], ["gains"]),
        helper.make_node("Equal", ["raw_gains", "gains"], ["cbf_kept"]),
        helper.make_node("Not", ["cbf_kept"], ["clipped"]),
        helper.make_node("Less", [ONNX_INPUT, "cbf_x_lo"], ["cbf_below"]),
        helper.make_node("Greater", [ONNX_INPUT, "cbf_x_hi"], ["cbf_above"]),
        helper.make_node("Or", ["cbf_below", "cbf_above"], ["out_of_range"]),
    ]
    return nodes, [numpy_helper.from_array(v, name) for name, v in constants.items()]


def _pipeline_graph(model: GainModel, dtype: str) -> Any:
    """The ONNX model of the scaler and the model, output (n·2,) or (n, 2) in the scaled
    target: skl2onnx's conversion for ``mlp`` and ``gp``, :func:`_interp_graph` for ``interp``.

    Raises:
        ModelError: skl2onnx cannot convert it.
    """
    from skl2onnx import to_onnx
    from skl2onnx.common.data_types import DoubleTensorType, FloatTensorType

    if model.kind == "interp":
        return _interp_graph(model, dtype)
    tensor_type = DoubleTensorType if dtype == "float64" else FloatTensorType
    try:
        return to_onnx(
            model.estimator.regressor_,
            initial_types=[(ONNX_INPUT, tensor_type([None, len(model.features)]))],
            target_opset={"": ONNX_OPSET, "ai.onnx.ml": 3},
        )
    except Exception as exc:  # skl2onnx raises many types for what it does not convert
        raise ModelError(f"skl2onnx cannot convert the {model.kind} model: {exc}") from None


def _interp_nodes(inner: Any, np_type: Any) -> tuple[list[Any], dict[str, Any]]:
    """(nodes, constants) of the baseline from the standardised ``cbf_z`` (n, d) to ``cbf_y``.

    One feature: u(z) = y_0 + Σ_i s_i (min(max(z, x_i), x_{i+1}) − x_i) with the slopes
    s_i = (y_{i+1} − y_i) / (x_{i+1} − x_i), which is ``np.interp`` (constant outside the
    knots) to rounding. Several: the gains of the knot nearest in |z − P_k|² (the first of
    equals, as ``np.argmin``).
    """
    from onnx import helper

    y = np.asarray(inner.y_, dtype=float)
    if inner.n_features_in_ > 1:
        constants = {
            "cbf_knots": inner.points_[None, :, :].astype(np_type),
            "cbf_knot_gains": y.astype(np_type),
            "cbf_one": np.array([1], dtype=np.int64),
            "cbf_axis": np.array([2], dtype=np.int64),
        }
        nodes = [
            helper.make_node("Unsqueeze", ["cbf_z", "cbf_one"], ["cbf_z3"]),
            helper.make_node("Sub", ["cbf_z3", "cbf_knots"], ["cbf_diff"]),
            helper.make_node("Mul", ["cbf_diff", "cbf_diff"], ["cbf_sq"]),
            helper.make_node("ReduceSum", ["cbf_sq", "cbf_axis"], ["cbf_d2"], keepdims=0),
            helper.make_node("ArgMin", ["cbf_d2"], ["cbf_nearest"], axis=1, keepdims=0),
            helper.make_node("Gather", ["cbf_knot_gains", "cbf_nearest"], ["cbf_y"], axis=0),
        ]
        return nodes, constants
    x = np.asarray(inner.x_, dtype=float)
    if len(x) == 1:  # one knot: its gains everywhere
        constants = {"cbf_zero": np.zeros((1, 2)), "cbf_y0": y[0]}
        nodes = [
            helper.make_node("Mul", ["cbf_z", "cbf_zero"], ["cbf_z0"]),
            helper.make_node("Add", ["cbf_z0", "cbf_y0"], ["cbf_y"]),
        ]
        return nodes, {k: v.astype(np_type) for k, v in constants.items()}
    slopes = (y[1:] - y[:-1]) / (x[1:] - x[:-1])[:, None]
    constants = {"cbf_x_left": x[:-1], "cbf_x_right": x[1:], "cbf_slopes": slopes, "cbf_y0": y[0]}
    nodes = [
        helper.make_node("Min", ["cbf_z", "cbf_x_right"], ["cbf_below_right"]),
        helper.make_node("Max", ["cbf_below_right", "cbf_x_left"], ["cbf_in_segment"]),
        helper.make_node("Sub", ["cbf_in_segment", "cbf_x_left"], ["cbf_run"]),
        helper.make_node("MatMul", ["cbf_run", "cbf_slopes"], ["cbf_rise"]),
        helper.make_node("Add", ["cbf_rise", "cbf_y0"], ["cbf_y"]),
    ]
    return nodes, {k: v.astype(np_type) for k, v in constants.items()}


def _interp_graph(model: GainModel, dtype: str) -> Any:
    """The ONNX model of the baseline: the input scaler, then :func:`_interp_nodes`."""
    from onnx import TensorProto, helper, numpy_helper

    scaler, inner, _ = _parts(model)
    np_type = np.float64 if dtype == "float64" else np.float32
    nodes, constants = _interp_nodes(inner, np_type)
    constants |= {
        "cbf_x_mean": np.asarray(scaler.mean_, dtype=np_type),
        "cbf_x_scale": np.asarray(scaler.scale_, dtype=np_type),
    }
    nodes = [
        helper.make_node("Sub", [ONNX_INPUT, "cbf_x_mean"], ["cbf_centred"]),
        helper.make_node("Div", ["cbf_centred", "cbf_x_scale"], ["cbf_z"]),
        *nodes,
    ]
    element = TensorProto.DOUBLE if dtype == "float64" else TensorProto.FLOAT
    d = len(model.features)
    graph = helper.make_graph(
        nodes,
        "interp",
        [helper.make_tensor_value_info(ONNX_INPUT, element, [None, d])],
        [helper.make_tensor_value_info("cbf_y", element, [None, 2])],
        [numpy_helper.from_array(v, name) for name, v in constants.items()],
    )
    return helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", ONNX_OPSET)], producer_name="cbfsweep"
    )


def model_onnx(model: GainModel, dtype: str = "float64") -> bytes:
    """The model as a serialised ONNX graph (module docstring), ``dtype`` throughout.

    Raises:
        ConfigError, ModelError: As :func:`check_onnx_export`; skl2onnx cannot convert it.
    """
    check_onnx_export(model, dtype)
    import onnx
    from onnx import TensorProto, helper

    d = len(model.features)
    graph_model = _pipeline_graph(model, dtype)
    graph = graph_model.graph
    nodes, initialisers = _tail_nodes(model, graph.output[0].name, dtype)
    graph.node.extend(nodes)
    graph.initializer.extend(initialisers)
    element = TensorProto.DOUBLE if dtype == "float64" else TensorProto.FLOAT
    types = (element, element, TensorProto.BOOL, TensorProto.BOOL)
    outputs = [
        helper.make_tensor_value_info(name, kind, [None, width])
        for name, kind, width in zip(ONNX_OUTPUTS, types, (2, 2, 2, d), strict=True)
    ]
    del graph.output[:]
    graph.output.extend(outputs)
    graph.name = f"cbfsweep_{model.kind}_gains"
    graph_model.doc_string = (
        f"cbfsweep {model.kind} gain model: features {', '.join(model.features)} -> "
        "gains (k1, k2) clipped to the gain range, raw_gains, clipped, out_of_range"
    )
    entry = graph_model.metadata_props.add()
    entry.key, entry.value = ONNX_METADATA_KEY, json.dumps(_plain(model_summary(model)))
    onnx.checker.check_model(graph_model, full_check=True)
    return bytes(graph_model.SerializeToString())


__all__ = [
    "EXPORT_SUFFIXES",
    "JSON_FORMAT",
    "JSON_FORMAT_VERSION",
    "ONNX_DTYPES",
    "ONNX_INPUT",
    "ONNX_METADATA_KEY",
    "ONNX_OUTPUTS",
    "check_onnx_export",
    "json_text",
    "model_json",
    "model_onnx",
    "model_summary",
]
