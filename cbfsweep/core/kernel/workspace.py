"""The arrays the kernel writes into: allocated once per run, outside the compiled loop.

Every ``@njit`` function of the kernel takes the arrays it fills as arguments, so the inner
loop allocates nothing. Spatial vectors are 6-vectors in Pinocchio's order, linear part first:
a motion (velocity, acceleration) is (v_O, ω), a force is (f, n), both expressed in world
axes at the world origin O (so the sums and differences of the recursions need no
transforms).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from .model import ChainModel, FrameSet

Array = npt.NDArray[np.float64]


class Workspace(NamedTuple):
    """Work and output arrays for a model with n joints and f frames.

    Attributes:
        R: World rotation of each joint frame, shape (n, 3, 3).
        p: World position of each joint origin [m], shape (n, 3).
        S: Motion subspace of each joint in world axes at O, (v_O, ω) per unit joint velocity,
            shape (n, 6).
        vel: Spatial velocity of each body [m/s, rad/s], shape (n, 6).
        acc: Spatial acceleration of each body [m/s², rad/s²], shape (n, 6).
        force: Spatial force on each body (its subtree after the backward pass) [N, N·m], (n, 6).
        h: First moment of mass m·c of each body about O [kg·m], shape (n, 3).
        I_O: Rotational inertia of each body about O, world axes [kg·m²], shape (n, 3, 3).
        composite_mass, composite_h, composite_inertia: The same summed over each joint's subtree
            (CRBA), shapes (n,), (n, 3), (n, 3, 3).
        frame_p: World position of each frame [m], shape (f, 3).
        J: Frame Jacobians, LOCAL_WORLD_ALIGNED, rows (linear, angular), shape (f, 6, n).
        drift: Classical acceleration J̇v of each frame point at zero joint acceleration [m/s²],
            shape (f, 3).
        M: Joint-space inertia [kg·m²], shape (n, n).
        L: Lower Cholesky factor of M, shape (n, n).
        nle: C(q, v)v + G(q) [N·m], shape (n,).
        tau: Work vector for torques [N·m], shape (n,).
        qdd: Work vector for joint accelerations [rad/s²], shape (n,).
        zeros: A vector of n zeros (a zero joint velocity or acceleration), shape (n,).
    """

    R: Array
    p: Array
    S: Array
    vel: Array
    acc: Array
    force: Array
    h: Array
    I_O: Array
    composite_mass: Array
    composite_h: Array
    composite_inertia: Array
    frame_p: Array
    J: Array
    drift: Array
    M: Array
    L: Array
    nle: Array
    tau: Array
    qdd: Array
    zeros: Array


def workspace(model: ChainModel, frames: FrameSet) -> Workspace:
    """Zeroed work arrays sized for ``model`` and ``frames``."""
    n = model.parent.shape[0]
    f = frames.joint.shape[0]
    return Workspace(
        R=np.zeros((n, 3, 3)),
        p=np.zeros((n, 3)),
        S=np.zeros((n, 6)),
        vel=np.zeros((n, 6)),
        acc=np.zeros((n, 6)),
        force=np.zeros((n, 6)),
        h=np.zeros((n, 3)),
        I_O=np.zeros((n, 3, 3)),
        composite_mass=np.zeros(n),
        composite_h=np.zeros((n, 3)),
        composite_inertia=np.zeros((n, 3, 3)),
        frame_p=np.zeros((f, 3)),
        J=np.zeros((f, 6, n)),
        drift=np.zeros((f, 3)),
        M=np.zeros((n, n)),
        L=np.zeros((n, n)),
        nle=np.zeros(n),
        tau=np.zeros(n),
        qdd=np.zeros(n),
        zeros=np.zeros(n),
    )


__all__ = ["Workspace", "workspace"]
