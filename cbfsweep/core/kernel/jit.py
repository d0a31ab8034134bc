"""How every kernel function is compiled: ``@njit(**JIT)`` or ``@njit(inline="always", **JIT)``
(:data:`ALLOCATING` for the one that allocates).

- ``cache=True``: compiled once per machine and kept in numba's on-disk cache (:mod:`.cache`
  drops it when the kernel's sources change);
- ``error_model="numpy"``: a division by zero gives inf or NaN, as in numpy and in the
  reference loop, instead of raising ``ZeroDivisionError`` (a diverging run's state becomes
  non-finite and the run stops at its next logged step);
- ``_nrt=False``: without numba's runtime, so without its reference counts. The kernel
  allocates nothing (every array comes from Python, which holds it for the call; slices are
  views), and with the runtime every read of an array out of a ``NamedTuple`` (``work.ws_c``,
  ``scene.frames``) and every inlined call's arguments cost an atomic increment and
  decrement of each array in it, which numba's pruning pass does not remove across the
  step's branches: two thirds of a filtered step's time. An ``np.empty`` or another
  allocation in a kernel function fails to compile (a TypingError), not at run time; the
  one function that allocates, ``mesh.path_minimum`` (its ``np.argsort``, once per run),
  takes :data:`ALLOCATING`, the same with the runtime. The option is numba's own
  (``numba.core.options``), not documented; numba is pinned to 0.68.
"""

from __future__ import annotations

from typing import Any

JIT: dict[str, Any] = {"cache": True, "error_model": "numpy", "_nrt": False}
ALLOCATING: dict[str, Any] = {"cache": True, "error_model": "numpy"}

__all__ = ["ALLOCATING", "JIT"]
