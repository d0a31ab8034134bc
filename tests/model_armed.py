"""Crafted model files that would run code when loaded carelessly (for the model-file tests).

Each creates a marker file as its side effect, so a test can prove it was not run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class PickleBomb:
    """Unpickling this object touches ``marker`` (``__reduce__`` names the call to make)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.marker,))


class StateBomb:
    """Building this object from its state (as skops does for a trusted type) touches a file."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __getstate__(self) -> dict[str, Any]:
        return {"marker": self.marker}

    def __setstate__(self, state: dict[str, Any]) -> None:
        Path(state["marker"]).touch()
        self.marker = state["marker"]

    def predict(self, X: Any) -> Any:
        return X
