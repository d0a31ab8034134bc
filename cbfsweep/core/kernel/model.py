"""A Pinocchio model as plain arrays, for the compiled (numba) kernel.

Pinocchio stays the source of the model: :func:`chain_model` reads a ``pin.Model`` built from
the URDF and copies what the kernel's equations need into numpy arrays, which ``@njit``
functions take directly. :func:`frame_set` does the same for the frames whose positions,
Jacobians and drifts the kernel computes (the protected bodies, the tool frame).

Numbering: kernel joint ``k`` is Pinocchio joint ``k + 1`` (Pinocchio's joint 0 is the
universe); its velocity index is ``k`` (every supported joint has one degree of freedom, so
``model.joints[k + 1].idx_v == k``). ``parent[k]`` is the kernel index of the parent joint, -1
for the universe, and ``parent[k] < k`` (Pinocchio orders joints parents first). Branches are
allowed (the Panda's two fingers both hang from the hand), as long as every joint is one of:

- revolute about an axis ``u`` of its own frame (``JointModelRX/RY/RZ``,
  ``JointModelRevoluteUnaligned``): the joint's motion is a rotation ``exp([u]× q)``;
- prismatic along ``u`` (``JointModelPX/PY/PZ``, ``JointModelPrismaticUnaligned``): a
  translation ``u q``.

Anything else (free-flyer, spherical, planar, continuous ``RUB*`` joints with nq = 2, helical,
mimic, composite) is refused with one :class:`~cbfsweep.exceptions.ConfigError` line naming the
joint. The controller's model and the plant's model are two :class:`ChainModel` values: the
kernel takes them as separate arguments, so a plant may differ from what the controller knows.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ...exceptions import ConfigError

Vector = npt.NDArray[np.float64]
Array = npt.NDArray[np.float64]
Index = npt.NDArray[np.int64]

#: ``ChainModel.kind`` of a revolute joint (q in rad, v in rad/s, τ in N·m).
REVOLUTE = 0
#: ``ChainModel.kind`` of a prismatic joint (q in m, v in m/s, τ in N).
PRISMATIC = 1

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


class ChainModel(NamedTuple):
    """The kinematic tree and inertias of an arm with n one-degree-of-freedom joints.

    Attributes:
        parent: Parent joint of each joint, -1 for the universe, shape (n,), int64.
        kind: :data:`REVOLUTE` or :data:`PRISMATIC`, shape (n,), int64.
        axis: Unit axis ``u`` in the joint's own frame, shape (n, 3).
        placement_rotation: The joint frame's rotation in the parent joint's frame at q = 0,
            shape (n, 3, 3).
        placement_translation: The joint frame's origin in the parent joint's frame [m],
            shape (n, 3).
        mass: Mass of the body the joint moves (its links merged) [kg], shape (n,).
        com: Its centre of mass in the joint frame [m], shape (n, 3).
        inertia: Its rotational inertia about the centre of mass, joint-frame axes [kg·m²],
            shape (n, 3, 3).
        armature: Added to M's diagonal and τ = armature·a (rotor inertia) [kg·m²], shape (n,).
        gravity: Gravity acceleration in the world [m/s²], shape (3,).
    """

    parent: Index
    kind: Index
    axis: Array
    placement_rotation: Array
    placement_translation: Array
    mass: Vector
    com: Array
    inertia: Array
    armature: Vector
    gravity: Vector


class FrameSet(NamedTuple):
    """Frames fixed to joints: their parent joint and placement.

    Attributes:
        joint: Kernel index of each frame's parent joint (-1: fixed to the world), shape (f,).
        R: Rotation of the frame in its joint's frame, shape (f, 3, 3).
        p: Origin of the frame in its joint's frame [m], shape (f, 3).
    """

    joint: Index
    R: Array
    p: Array


def _joint_kind_and_axis(model: pin.Model, j: int) -> tuple[int, tuple[float, float, float]]:
    """The kind and unit axis of Pinocchio joint ``j``, or ConfigError naming it."""
    joint = model.joints[j]
    short = joint.shortname()
    name = model.names[j]
    if joint.nq != 1 or joint.nv != 1:
        raise ConfigError(
            f"the compiled kernel takes revolute and prismatic joints of one degree of freedom; "
            f"joint {name!r} is {short} (nq={joint.nq}, nv={joint.nv})"
        )
    if short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return REVOLUTE, _AXES[short[-1]]
    if short in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return PRISMATIC, _AXES[short[-1]]
    if short in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(joint.extract().axis, dtype=float)
        axis = axis / np.linalg.norm(axis)
        kind = REVOLUTE if short == "JointModelRevoluteUnaligned" else PRISMATIC
        return kind, (float(axis[0]), float(axis[1]), float(axis[2]))
    raise ConfigError(
        f"the compiled kernel takes revolute and prismatic joints only; joint {name!r} is {short}"
    )


def chain_model(model: pin.Model) -> ChainModel:
    """The plain-array description of ``model`` (a tree of 1-DoF revolute/prismatic joints).

    Raises:
        ConfigError: A joint of another type (one line naming the joint and its type).
    """
    n = model.njoints - 1
    parent = np.empty(n, dtype=np.int64)
    kind = np.empty(n, dtype=np.int64)
    axis = np.empty((n, 3))
    placement_rotation = np.empty((n, 3, 3))
    placement_translation = np.empty((n, 3))
    mass = np.empty(n)
    com = np.empty((n, 3))
    inertia = np.empty((n, 3, 3))
    for k in range(n):
        j = k + 1
        kind[k], axis[k] = _joint_kind_and_axis(model, j)
        if model.joints[j].idx_v != k:
            raise ConfigError(
                f"joint {model.names[j]!r} has velocity index {model.joints[j].idx_v}, expected {k}"
            )
        parent[k] = model.parents[j] - 1
        placement_rotation[k] = model.jointPlacements[j].rotation
        placement_translation[k] = model.jointPlacements[j].translation
        body = model.inertias[j]
        mass[k] = body.mass
        com[k] = body.lever
        inertia[k] = body.inertia
    return ChainModel(
        parent=parent,
        kind=kind,
        axis=axis,
        placement_rotation=placement_rotation,
        placement_translation=placement_translation,
        mass=mass,
        com=com,
        inertia=inertia,
        armature=np.array(model.armature, dtype=float),
        gravity=np.array(model.gravity.linear, dtype=float),
    )


def frame_set(model: pin.Model, frames: list[str] | list[int]) -> FrameSet:
    """The frames named (or numbered, Pinocchio frame ids) in ``frames``, in that order.

    Raises:
        ConfigError: A name that is not a frame of ``model``, or an id out of range.
    """
    ids = []
    for frame in frames:
        if isinstance(frame, str):
            if not model.existFrame(frame):
                raise ConfigError(f"frame {frame!r} is not a frame of the model {model.name!r}")
            ids.append(model.getFrameId(frame))
        else:
            if not 0 <= int(frame) < model.nframes:
                raise ConfigError(f"frame id {frame} is not in 0..{model.nframes - 1}")
            ids.append(int(frame))
    f = len(ids)
    joint = np.empty(f, dtype=np.int64)
    R = np.empty((f, 3, 3))
    p = np.empty((f, 3))
    for i, fid in enumerate(ids):
        frame = model.frames[fid]
        joint[i] = frame.parentJoint - 1
        R[i] = frame.placement.rotation
        p[i] = frame.placement.translation
    return FrameSet(joint=joint, R=R, p=p)


__all__ = ["PRISMATIC", "REVOLUTE", "ChainModel", "FrameSet", "chain_model", "frame_set"]
