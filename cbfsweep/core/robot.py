"""The robot: a Pinocchio model of the UR10 (or any URDF) and the dynamics terms the rest needs.

All quantities are in SI units; Jacobians are translational (3×nv) in the
LOCAL_WORLD_ALIGNED frame, i.e. world axes at the end-effector point.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..exceptions import ConfigError
from .bodies import builtin_urdf, ur10_urdf_path
from .config import Scenario
from .plant import PlantSpec

logger = logging.getLogger(__name__)

Vector = npt.NDArray[np.float64]
Matrix = npt.NDArray[np.float64]


@contextmanager
def _native_stderr_captured() -> Iterator[list[str]]:
    """Send what native code writes to file descriptor 2 into a list, not the terminal.

    urdfdom (through Pinocchio) prints its parse errors with ``std::cerr``, below Python's
    ``sys.stderr``, so they would stand before the CLI's one error line. Descriptor 2 points at
    an anonymous temporary file (not a pipe, which a long message could fill) while the block
    runs; the list holds the captured text afterwards, and descriptor 2 is restored in any case.
    """
    captured: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with tempfile.TemporaryFile() as sink:
            os.dup2(sink.fileno(), 2)
            try:
                yield captured
            finally:
                os.dup2(saved, 2)
                sink.seek(0)
                captured.append(sink.read().decode("utf-8", errors="replace"))
    finally:
        os.close(saved)


def _first_error(native: str) -> str:
    """The first message line urdfdom printed (``Error:   Joint [j] is ...``), or ""."""
    for line in native.splitlines():
        text = line.strip()
        if text and not text.startswith("at line"):
            return text.removeprefix("Error:").strip()
    return ""


@dataclass(frozen=True)
class Limits:
    """URDF limits, shape (nv,): velocity [rad/s] and effort [N·m]."""

    velocity: Vector
    effort: Vector


class Robot:
    """A Pinocchio model with one end-effector frame.

    Build it once per process (it is not shipped between processes).

    Args:
        scenario: Supplies the URDF path, frame name and gravity.
    """

    def __init__(self, scenario: Scenario) -> None:
        if scenario.urdf:
            path = Path(scenario.urdf)
        elif scenario.robot:
            path = builtin_urdf(scenario.robot)
        else:
            path = ur10_urdf_path()
        if not path.is_file():
            if path.exists():  # a folder, a FIFO, a device: never read
                raise ConfigError(f"urdf: {path} is not a regular file")
            raise ConfigError(f"urdf: no such file {path}")
        with _native_stderr_captured() as native:
            try:
                self.model: pin.Model = pin.buildModelFromUrdf(str(path))
                failure = None
            except (RuntimeError, ValueError) as exc:
                failure = str(exc)
        if native[0].strip():
            logger.debug("urdfdom on %s: %s", path, native[0].strip())
        if failure is not None:
            detail = _first_error(native[0])
            raise ConfigError(
                f"urdf: cannot load {path}: {failure}" + (f" (urdfdom: {detail})" if detail else "")
            )
        self.urdf_path = path
        if not self.model.existFrame(scenario.frame):
            names = [f.name for f in self.model.frames if f.name != "universe"]
            raise ConfigError(
                f"frame {scenario.frame!r} is not in {path.name}; available: {', '.join(names)}"
            )
        if self.model.nq != self.model.nv:
            raise ConfigError(
                f"only joints with nq == nv are supported, got nq={self.model.nq}, "
                f"nv={self.model.nv}"
            )
        uses_q0 = scenario.motion.kind in ("sweep", "cartesian")  # else: the first point
        if uses_q0 and len(scenario.q0) != self.model.nq:
            raise ConfigError(
                f"q0 has {len(scenario.q0)} entries but the robot has {self.model.nq} joints"
            )
        for j in range(1, self.model.njoints):
            if self.model.joints[j].nv != 1:
                raise ConfigError(
                    f"only joints of one degree of freedom are supported; {self.model.names[j]} "
                    f"has {self.model.joints[j].nv}"
                )
        self.model.gravity.linear = np.asarray(scenario.gravity, dtype=float)
        self.frame_id: int = self.model.getFrameId(scenario.frame)
        self.data: pin.Data = self.model.createData()
        self.nv: int = self.model.nv
        self.limits = Limits(
            velocity=np.array(self.model.velocityLimit, dtype=float),
            effort=np.array(self.model.effortLimit, dtype=float),
        )
        logger.debug("loaded %s (nq=%d), frame %s", path, self.model.nq, scenario.frame)
        if scenario.locked_joints is not None and set(self.joint_names) <= set(
            scenario.locked_joints
        ):
            logger.warning(
                "locked_joints holds every joint of %s (%d): the filter can never act "
                "(τ_qp = 0 at every step), so every run is the nominal run",
                path.name,
                self.nv,
            )

    @property
    def joint_names(self) -> list[str]:
        """The joints' names in velocity order (one velocity each)."""
        names = [""] * self.nv
        for j in range(1, self.model.njoints):
            names[self.model.joints[j].idx_v] = self.model.names[j]
        return names

    def point_frame(self, frame: str, offset: tuple[float, float, float]) -> int:
        """The id of a frame at ``offset`` [m] in ``frame``'s coordinates (added if new).

        Raises:
            ConfigError: ``frame`` is not a frame of the robot (the message lists them).
        """
        if not self.model.existFrame(frame):
            names = [f.name for f in self.model.frames if f.name != "universe"]
            raise ConfigError(
                f"body frame {frame!r} is not in {self.urdf_path.name}; "
                f"available: {', '.join(names)}"
            )
        parent_id = self.model.getFrameId(frame)
        if not any(offset):
            return parent_id
        name = f"cbfsweep:{frame}+{offset[0]!r},{offset[1]!r},{offset[2]!r}"
        if not self.model.existFrame(name):
            parent = self.model.frames[parent_id]
            placement = parent.placement * pin.SE3(np.eye(3), np.asarray(offset, dtype=float))
            self.model.addFrame(
                pin.Frame(name, parent.parentJoint, parent_id, placement, pin.FrameType.OP_FRAME)
            )
            self.data = self.model.createData()
        return int(self.model.getFrameId(name))

    def frame_positions(self, q: Vector, frame_ids: list[int]) -> list[tuple[float, float, float]]:
        """World positions of the frames ``frame_ids`` at ``q`` [m]."""
        pin.framesForwardKinematics(self.model, self.data, q)
        out = []
        for i in frame_ids:
            x, y, z = self.data.oMf[i].translation.tolist()
            out.append((x, y, z))
        return out

    def position(self, q: Vector) -> Vector:
        """End-effector position p(q) [m], shape (3,)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array(self.data.oMf[self.frame_id].translation)

    def positions(self, qs: Matrix) -> Matrix:
        """End-effector positions for each row of ``qs`` (N, nq) -> (N, 3) [m]."""
        return np.array([self.position(q) for q in qs])

    def jacobian(self, q: Vector) -> Matrix:
        """Translational Jacobian J(q) = ∂p/∂q, world-aligned, shape (3, nv) [m/rad]."""
        J = pin.computeFrameJacobian(
            self.model, self.data, q, self.frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        return np.array(J.reshape(6, self.nv)[:3])  # (6,) when nv = 1

    def jdot_v(self, q: Vector, v: Vector) -> Vector:
        """J̇(q, v)·v, the classical (not spatial) drift acceleration of the point [m/s²]."""
        pin.forwardKinematics(self.model, self.data, q, v, np.zeros(self.nv))
        pin.updateFramePlacement(self.model, self.data, self.frame_id)
        acc = pin.getFrameClassicalAcceleration(
            self.model, self.data, self.frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        return np.array(acc.linear)

    def mass_matrix(self, q: Vector) -> Matrix:
        """Joint-space inertia M(q) [kg·m²], shape (nv, nv), symmetrised."""
        M = pin.crba(self.model, self.data, q)
        return np.array(np.triu(M) + np.triu(M, 1).T)

    def nonlinear_effects(self, q: Vector, v: Vector) -> Vector:
        """C(q, v)·v + G(q) [N·m], shape (nv,)."""
        return np.array(pin.nonLinearEffects(self.model, self.data, q, v))

    def gravity_torque(self, q: Vector) -> Vector:
        """G(q) [N·m], shape (nv,)."""
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, q))

    def forward_dynamics(self, q: Vector, v: Vector, tau: Vector) -> Vector:
        """Joint acceleration a = M⁻¹(τ − C v − G) [rad/s²] by the articulated-body algorithm."""
        return np.array(pin.aba(self.model, self.data, q, v, tau))

    def plant_model(self, spec: PlantSpec) -> pin.Model:
        """The simulated robot's model (:mod:`cbfsweep.core.plant`): a copy of :attr:`model`
        with every link's mass and rotational inertia times ``link_mass_scale``, then the
        payload, a point mass at ``payload_com`` in the tool frame (:attr:`frame_id`), added
        to the inertia of the joint that carries that frame."""
        plant = pin.Model(self.model)
        scale = spec.link_mass_scale
        for j in range(1, plant.njoints):
            inertia = plant.inertias[j]
            plant.inertias[j] = pin.Inertia(
                inertia.mass * scale, np.array(inertia.lever), np.array(inertia.inertia) * scale
            )
        if spec.payload_mass > 0.0:
            frame = plant.frames[self.frame_id]
            payload = pin.Inertia(spec.payload_mass, np.array(spec.payload_com), np.zeros((3, 3)))
            joint = frame.parentJoint
            plant.inertias[joint] = plant.inertias[joint] + frame.placement.act(payload)
        return plant
