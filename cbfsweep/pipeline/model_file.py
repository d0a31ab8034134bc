"""A gain model's file: a skops archive of the estimator and its metadata, read safely.

A model file (suffix ``.skops``) is a :mod:`skops.io` archive of a dict ``{"format",
"format_version", "estimator", "metadata"}`` with the metadata as a JSON string. skops stores
the estimator's parameters as ``.npy`` arrays plus a JSON schema of the objects, and on loading
it builds only types it is told to trust: the ones skops itself trusts (scikit-learn estimators,
numpy) and :data:`TRUSTED_TYPES`. A file naming any other type is refused before anything is
built, so a shared model file cannot run code. A pickle (the joblib files of format version 1)
can run code while it is read, so it is refused without being unpickled.
"""

from __future__ import annotations

import importlib.metadata
import json
import logging
import math
import platform
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import skops.io as sio

from .. import __version__
from ..core.config import Scenario, scenario_from_dict, scenario_hash
from ..exceptions import ConfigError, ModelError
from ..results.files import file_head, write_atomically
from ..results.json_files import check_shape, parse_json
from .estimators import MODEL_KINDS, TARGET_SPACES
from .model_features import RADIUS_FEATURE
from .table_score import TABLE_SCORES

logger = logging.getLogger(__name__)

MODEL_FORMAT = "cbfsweep-gain-model"
#: 1: a joblib pickle (refused, it can run code); 2: a skops archive (r_o only); 3: the same
#: with the feature names' trained ranges in the metadata (``feature_ranges``).
MODEL_FORMAT_VERSION = 3
#: Format versions :meth:`GainModel.load` reads (a version-2 file is a model of r_o alone).
READABLE_FORMAT_VERSIONS = (2, 3)
#: Suffix of a model file.
MODEL_SUFFIX = ".skops"
#: Types a model file may hold beyond those skops trusts by default: the GP kernel and the
#: interpolation baseline. Any other type in a file is refused before the file is loaded.
TRUSTED_TYPES = (
    "cbfsweep.pipeline.surrogate.BestGainInterpolator",
    "sklearn.gaussian_process.kernels.ConstantKernel",
    "sklearn.gaussian_process.kernels.Product",
    "sklearn.gaussian_process.kernels.RBF",
    "sklearn.gaussian_process.kernels.Sum",
    "sklearn.gaussian_process.kernels.WhiteKernel",
)
#: First bytes of a zip archive (a skops file is one).
_ZIP_MAGIC = b"PK\x03\x04"
#: First bytes of a pickle (protocol ≥ 2) and of joblib's compressed pickles.
_PICKLE_MAGICS = (b"\x80", b"\x78", b"\x1f\x8b", b"BZh", b"\xfd7zXZ", b"]\x00\x00", b'\x04"M\x18')
_PICKLE_SUFFIXES = (".joblib", ".pkl", ".pickle")
#: The types of the metadata's fields as :meth:`ModelMetadata.as_dict` writes them
#: (``results.json_files``); the values are checked when the metadata is built.
METADATA_SHAPE = {
    "kind": "string",
    "seed": "integer",
    "target_space": "string",
    "features": ["string"],
    "targets": ["string"],
    "dataset_sha256": "string",
    "dataset_rows": "integer",
    "r_o_values": ["number"],
    "gain_range": ["number"],
    "versions?": {"*": "string"},
    "created_at?": "string",
    "dataset_path?": "string",
    "scenario_hash?": "string",
    "feature_ranges?": "any",
    "top_ranks?": "integer?",
    "score?": "string",
}


@dataclass(frozen=True)
class ModelMetadata:
    """What a model file says about itself.

    Attributes:
        kind: ``mlp``, ``gp`` or ``interp``.
        seed: Seed of the fit.
        target_space: ``linear`` or ``log`` (targets before the [0, 1] scaling).
        features: Input names: ``r_o`` first, then the scenario fields of a family table
            (``("r_o",)`` for a single-scenario table).
        targets: Output names, ``("k1", "k2")``.
        dataset_sha256: SHA-256 of the canonical training table (:func:`dataset_sha256`).
        dataset_rows: Rows of the training table.
        r_o_values: Distinct radii of the training table [m].
        gain_range: (κ_min, κ_max) of the sweep grid; predictions are clipped to it.
        versions: Package versions at training time.
        created_at: UTC time stamp (ISO 8601).
        dataset_path: Where the training table was read from, if known.
        scenario_hash: Hash of the scenario the training runs were simulated with ("" when
            the model was trained without one: ``train`` without ``--db`` or ``--scenario``).
        scenario: That scenario, every field (:meth:`Scenario.as_dict`), or None.
        cv: Leave-one-radius-out summary (:func:`cv_summary`: ``mae_k1, mae_k2, rmse_k1,
            rmse_k2, log_err``, ``coverage`` for ``gp``; with ``train --simulate-cv`` also
            ``good_folds`` and ``score_vs_grid``), or None when not cross-validated (fewer
            than three radii).
        cv_folds: One record per held-out radius (:func:`leave_one_radius_out`), or None.
        cv_simulated: One record per simulated fold (``cbfsweep.pipeline.validate.simulated_cv``),
            or None without ``--simulate-cv``.
        feature_ranges: (min, max) of every feature over the training table; None in a
            version-2 file (r_o only: :attr:`ranges` derives it from ``r_o_values``).
        loso: Leave-one-scenario-out summary (``train --loso``:
            :func:`cbfsweep.pipeline.validate.leave_one_scenario_out`), or None.
        loso_folds: One record per held-out scenario point and radius, or None.
        top_ranks: The model was fitted on the rows of rank ≤ it only; None: on every row.
        score: The score that ranked its training table (:data:`TABLE_SCORES`): ``paper``
            (also a file that does not say) or ``robust`` (docs/scoring.md).
    """

    kind: str
    seed: int
    target_space: str
    features: tuple[str, ...]
    targets: tuple[str, ...]
    dataset_sha256: str
    dataset_rows: int
    r_o_values: tuple[float, ...]
    gain_range: tuple[float, float]
    versions: dict[str, str] = field(default_factory=dict)
    created_at: str = ""
    dataset_path: str = ""
    scenario_hash: str = ""
    scenario: dict[str, Any] | None = None
    cv: dict[str, float] | None = None
    cv_folds: list[dict[str, Any]] | None = None
    cv_simulated: list[dict[str, Any]] | None = None
    feature_ranges: dict[str, tuple[float, float]] | None = None
    loso: dict[str, float] | None = None
    loso_folds: list[dict[str, Any]] | None = None
    top_ranks: int | None = None
    score: str = "paper"

    def __post_init__(self) -> None:
        if self.score not in TABLE_SCORES:
            raise ModelError(
                f"a model's score must be one of {', '.join(TABLE_SCORES)}, got {self.score!r}"
            )
        if not self.features or self.features[0] != RADIUS_FEATURE:
            raise ModelError(f"a model's first feature must be r_o, got {list(self.features)}")
        if len(set(self.features)) != len(self.features):
            raise ModelError(f"a model's features must be distinct, got {list(self.features)}")
        if self.feature_ranges is not None:
            if set(self.feature_ranges) != set(self.features):
                raise ModelError(
                    f"the model's feature ranges name {sorted(self.feature_ranges)}, "
                    f"its features are {list(self.features)}"
                )
            for name, (lo, hi) in self.feature_ranges.items():
                if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                    raise ModelError(f"feature {name}: range must be finite, min ≤ max")
        if self.kind not in MODEL_KINDS:
            raise ModelError(
                f"model kind must be one of {', '.join(MODEL_KINDS)}, got {self.kind!r}"
            )
        if self.target_space not in TARGET_SPACES:
            raise ModelError(
                f"target space must be one of {', '.join(TARGET_SPACES)}, got {self.target_space!r}"
            )
        if not self.r_o_values:
            raise ModelError("a model must have been trained on at least one radius")
        lo, hi = self.gain_range
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ModelError(f"gain range must satisfy 0 < min ≤ max, got {self.gain_range}")
        if self.scenario is not None:
            try:
                trained = scenario_from_dict(dict(self.scenario), source="the model's scenario")
            except (ConfigError, TypeError, ValueError) as exc:
                raise ModelError(str(exc)) from None
            if scenario_hash(trained) != self.scenario_hash:
                raise ModelError(
                    f"the model's scenario has hash {scenario_hash(trained)}, "
                    f"not the {self.scenario_hash!r} it records"
                )

    @property
    def trained_scenario(self) -> Scenario | None:
        """The scenario of the training runs, or None when the model does not record one."""
        if self.scenario is None:
            return None
        return scenario_from_dict(dict(self.scenario), source="the model's scenario")

    @property
    def r_o_range(self) -> tuple[float, float]:
        """(min, max) of the trained radii [m]."""
        return min(self.r_o_values), max(self.r_o_values)

    @property
    def ranges(self) -> dict[str, tuple[float, float]]:
        """(min, max) of every feature over the training table, in feature order."""
        if self.feature_ranges is None:
            return {RADIUS_FEATURE: self.r_o_range}
        return {name: self.feature_ranges[name] for name in self.features}

    @property
    def scenario_features(self) -> tuple[str, ...]:
        """The features read from a scenario (every feature but r_o)."""
        return self.features[1:]

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists), with ``r_o_range``."""
        out = asdict(self)
        for key in ("features", "targets", "r_o_values", "gain_range"):
            out[key] = list(out[key])
        if self.feature_ranges is not None:
            out["feature_ranges"] = {k: list(v) for k, v in self.feature_ranges.items()}
        out["r_o_range"] = list(self.r_o_range)
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ModelMetadata:
        """Inverse of :meth:`as_dict` (also of a version-2 file's metadata, without ranges)."""
        values = {k: v for k, v in values.items() if k != "r_o_range"}
        try:
            ranges = values.get("feature_ranges")
            return cls(
                **{
                    **values,
                    "features": tuple(values["features"]),
                    "targets": tuple(values["targets"]),
                    "r_o_values": tuple(float(r) for r in values["r_o_values"]),
                    "gain_range": (float(values["gain_range"][0]), float(values["gain_range"][1])),
                    "feature_ranges": None
                    if ranges is None
                    else {str(k): (float(v[0]), float(v[1])) for k, v in ranges.items()},
                }
            )
        except (KeyError, TypeError, IndexError, ValueError, AttributeError) as exc:
            raise ModelError(f"the model's metadata is incomplete or malformed: {exc}") from None


def package_versions() -> dict[str, str]:
    """Versions of the packages a model file depends on."""
    out = {"python": platform.python_version(), "cbfsweep": __version__}
    for name in ("numpy", "scipy", "scikit-learn", "pandas", "joblib", "skops"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "missing"
    return out


def write_model_file(estimator: Any, metadata: ModelMetadata, path: Path | str) -> Path:
    """Write ``estimator`` and ``metadata`` as a model file (atomically).

    Raises:
        ModelError: The file cannot be written.
    """
    path = Path(path)
    if not path.name or path.is_dir():
        raise ModelError(f"{path}: is a folder; give the model file's name")
    payload = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "estimator": estimator,
        "metadata": json.dumps(metadata.as_dict(), allow_nan=True),
    }
    return write_atomically(
        path, lambda tmp: sio.dump(payload, tmp), error=ModelError, what="the model"
    )


def read_model_file(path: Path | str) -> tuple[Any, ModelMetadata]:
    """The estimator and metadata of a model file written by :func:`write_model_file`,
    building only trusted types.

    Raises:
        ModelError: Missing file, a pickle, a file naming an untrusted type, not a
            cbfsweep gain model, corrupt, or another format version.
    """
    path = Path(path)
    head = file_head(
        path, len(_ZIP_MAGIC), error=ModelError, missing="no such model file", what=" the model"
    )
    if head != _ZIP_MAGIC:
        if head.startswith(_PICKLE_MAGICS) or path.suffix.lower() in _PICKLE_SUFFIXES:
            raise ModelError(
                f"{path}: pickle model files are not loaded because they can run code; "
                "retrain with cbfsweep train"
            )
        raise ModelError(f"{path}: not a readable cbfsweep gain model (not a skops file)")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            untrusted = sio.get_untrusted_types(file=path)
            refused = sorted(set(untrusted) - set(TRUSTED_TYPES))
            if refused:
                raise ModelError(
                    f"{path}: the model file holds types that are not trusted, so it is not "
                    f"loaded: {', '.join(refused)}"
                )
            payload = sio.load(path, trusted=list(untrusted))
    except ModelError:
        raise
    except Exception as exc:  # a corrupt or foreign archive raises anything
        raise ModelError(
            f"{path}: not a readable cbfsweep gain model ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise ModelError(f"{path}: not a cbfsweep gain model (no '{MODEL_FORMAT}' header)")
    if payload.get("format_version") not in READABLE_FORMAT_VERSIONS:
        raise ModelError(
            f"{path}: model format version {payload.get('format_version')!r}, "
            f"this cbfsweep reads versions "
            f"{', '.join(map(str, READABLE_FORMAT_VERSIONS))}"
        )
    text = payload.get("metadata") or "{}"
    source = f"{path}: the model's metadata"
    if not isinstance(text, str | bytes):
        raise ModelError(f"{source} is not JSON text")
    values = parse_json(text, source=source, error=ModelError)
    check_shape(values, METADATA_SHAPE, source=source, error=ModelError)
    try:
        metadata = ModelMetadata.from_dict(values)
    except ModelError as exc:
        raise ModelError(f"{path}: {exc}") from None
    for warning in caught:
        logger.warning("%s: %s", path, warning.message)
    estimator = payload.get("estimator")
    if not hasattr(estimator, "predict"):
        raise ModelError(f"{path}: the model file holds no estimator")
    return estimator, metadata


__all__ = [
    "METADATA_SHAPE",
    "MODEL_FORMAT",
    "MODEL_FORMAT_VERSION",
    "MODEL_SUFFIX",
    "READABLE_FORMAT_VERSIONS",
    "TRUSTED_TYPES",
    "ModelMetadata",
    "package_versions",
    "read_model_file",
    "write_model_file",
]
