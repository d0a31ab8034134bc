"""Hypothesis strategies for TOML documents: random values of every TOML type, as text."""

from __future__ import annotations

import json
import math
from typing import Any

from hypothesis import strategies as st

SCALARS = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),  # TOML allows any; float() does not
    st.sampled_from([0, 1, -1, 10**400]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=1e-320, max_value=1e-3),
    st.sampled_from([1e-6, 1e7, 1e300, 5e-324, 0.0, -0.0]),
    st.text(max_size=12),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=8),
        st.dictionaries(st.sampled_from(["linspace", "logspace", "x"]), inner, max_size=2),
    ),
    max_leaves=12,
)


def toml_value(value: Any) -> str:
    """``value`` as a TOML literal (inline tables for dicts)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + "}"


def toml_table(name: str, keys: list[str]) -> st.SearchStrategy[str]:
    """A ``[name]`` table of some of ``keys`` (and now and then an unknown one)."""
    key = st.one_of(st.sampled_from(keys), st.just("unknown_key"))
    body = st.dictionaries(key, VALUES, max_size=6)
    return body.map(
        lambda table: f"[{name}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in table.items())
    )
