"""How every kernel function is compiled: ``@njit(**JIT)`` or ``@njit(inline="always", **JIT)``.

- ``cache=True``: compiled once per machine and kept in numba's on-disk cache (:mod:`.cache`
  drops it when the kernel's sources change);
- ``error_model="numpy"``: a division by zero gives inf or NaN, as in numpy and in the
  reference loop, instead of raising ``ZeroDivisionError`` (a diverging run's state becomes
  non-finite and the run stops at its next logged step).
"""

from __future__ import annotations

from typing import Any

JIT: dict[str, Any] = {"cache": True, "error_model": "numpy"}

__all__ = ["JIT"]
