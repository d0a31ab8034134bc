"""One control step's model terms in one compiled call: what the loop needs at (q, v).

:func:`state_terms` fills, for the frames of a :class:`~.model.FrameSet`, their positions,
Jacobians and drifts J̇v, and the joint-space M(q), its Cholesky factor and C(q, v)v + G(q),
each by the function of :mod:`.kinematics` or :mod:`.dynamics` that states its equation.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from .dynamics import cholesky, crba, pose_terms, rnea_forces
from .jit import JIT
from .kinematics import frame_classical_acceleration, frame_jacobian, frame_positions, joint_motions
from .model import ChainModel, FrameSet
from .workspace import Workspace

Array = npt.NDArray[np.float64]


@njit(**JIT)
def state_terms(model: ChainModel, frames: FrameSet, q: Array, v: Array, ws: Workspace) -> bool:
    """Fill ``ws.frame_p``, ``ws.J``, ``ws.drift``, ``ws.M``, ``ws.L`` and ``ws.nle`` at (q, v).

    The drift comes from the body motions at zero joint acceleration without gravity; the
    non-linear effects from RNEA at zero joint acceleration with gravity.

    Args:
        model, frames: The chain and its frames.
        q, v: Joint positions and velocities, shape (n,) [rad, rad/s].
        ws: Work and output arrays (:func:`~.workspace.workspace`).

    Returns:
        False if M is not positive definite (``ws.L`` is then incomplete).
    """
    pose_terms(model, q, ws)
    frame_positions(frames, ws.R, ws.p, ws.frame_p)
    joint_motions(model, ws.S, v, ws.zeros, False, ws.vel, ws.acc)
    for i in range(frames.joint.shape[0]):
        frame_jacobian(model, frames, i, ws.S, ws.frame_p, ws.J[i])
        frame_classical_acceleration(frames, i, ws.vel, ws.acc, ws.frame_p, ws.drift[i])
    crba(model, ws, ws.M)
    joint_motions(model, ws.S, v, ws.zeros, True, ws.vel, ws.acc)
    rnea_forces(model, ws, ws.zeros, ws.nle)
    return cholesky(ws.M, ws.L)


__all__ = ["state_terms"]
