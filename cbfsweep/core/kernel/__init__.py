"""The compiled (numba) kernel: the model's physics as ``@njit`` functions on plain arrays.

- :mod:`.model`: a ``pin.Model`` (from the URDF) as arrays (:class:`ChainModel`,
  :class:`FrameSet`); joints other than 1-DoF revolute/prismatic are refused;
- :mod:`.workspace`: the arrays the kernel writes, allocated once;
- :mod:`.kinematics`: joint poses, motion subspaces, body motions, frame positions,
  Jacobians and drifts J̇v;
- :mod:`.dynamics`: body inertias, CRBA, RNEA, Cholesky;
- :mod:`.terms`: one step's terms in one call;
- :mod:`.tracking`: forward dynamics and one whole computed-torque run (no filter).
- :mod:`.run`: one whole filtered run in one call (:mod:`.metrics`: its metrics, accumulated
  per step), held to ``Simulator.run`` through :mod:`cbfsweep.core.compiled` (a simulator's
  run as the kernel's arrays and back).
- :mod:`.plant`: the plant's q̈ with its own model and joint friction (implicit in the step);
- :mod:`.mesh`: the exact minimum over a path of the distance from the protected links'
  collision triangles to sphere obstacles, held to coal (``meshes.MeshClearance``).

Pinocchio builds the model and is the reference: ``tests/test_kernel_physics.py`` holds each
quantity to it. Functions compile on first use and are cached on disk (``cache=True``);
:mod:`.cache` drops that cache when any of the kernel's sources changed.
"""

from __future__ import annotations

from pathlib import Path

from .cache import drop_stale_cache
from .model import PRISMATIC, REVOLUTE, ChainModel, FrameSet, chain_model, frame_set
from .workspace import Workspace, workspace

# before any compiled function is loaded (numba reads its cache at a function's first call)
drop_stale_cache(Path(__file__).resolve().parent)

__all__ = [
    "PRISMATIC",
    "REVOLUTE",
    "ChainModel",
    "FrameSet",
    "Workspace",
    "chain_model",
    "frame_set",
    "workspace",
]
