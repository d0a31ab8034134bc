"""The protected spheres of a run, as frames of the robot's Pinocchio model.

The end-effector sphere of the paper (radius ``r_ee`` at ``frame``) is always body 0.
``bodies = "arm"`` adds the robot's builtin whole-arm model (:mod:`cbfsweep.core.bodies`, which
covers the URDF collision meshes); a list of ``{frame, offset, radius}`` tables adds those
spheres. A sphere with an offset gets a frame of its own (an operational frame on the same
joint), so Pinocchio gives its position, Jacobian and drift directly.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..exceptions import ScenarioError
from .bodies import builtin_bodies, robot_name
from .config import Scenario
from .robot import Robot

#: The three wrist joints of a UR arm: the paper locks them (τ_qp = 0 there).
UR_WRISTS = ("wrist_1_joint", "wrist_2_joint", "wrist_3_joint")


@dataclass(frozen=True)
class BodyFrame:
    """One protected sphere: its Pinocchio frame and radius.

    Attributes:
        name: ``frame`` or ``frame+[x, y, z]`` (the offset in the frame) for messages.
        frame_id: The frame whose origin is the sphere's centre.
        radius: Radius [m].
        is_end_effector: The paper's end-effector sphere (body 0).
    """

    name: str
    frame_id: int
    radius: float
    is_end_effector: bool = False


def body_frames(robot: Robot, scenario: Scenario) -> list[BodyFrame]:
    """The protected spheres of ``scenario`` on ``robot``, the end-effector sphere first.

    Raises:
        ScenarioError: ``bodies = "arm"`` for a robot without a builtin model, or a sphere on
            a frame the robot does not have.
    """
    out = [BodyFrame(scenario.frame, robot.frame_id, scenario.r_ee, is_end_effector=True)]
    if scenario.bodies == "ee":
        return out
    if scenario.bodies == "arm":
        name = scenario.robot or robot_name(robot.urdf_path)
        if name is None:
            raise ScenarioError(
                f"bodies = 'arm' needs a robot with a builtin sphere model (ur10, ur5, panda); "
                f"{robot.urdf_path.name} has none: give the spheres as [[scenario.bodies]]"
            )
        spheres = [
            (s.frame, (s.offset[0], s.offset[1], s.offset[2]), s.radius)
            for s in builtin_bodies(name)
        ]
    else:
        assert not isinstance(scenario.bodies, str)
        spheres = [(b.frame, b.offset, b.radius) for b in scenario.bodies]
    for frame, offset, radius in spheres:
        label = frame if not any(offset) else f"{frame}+[{', '.join(f'{x:g}' for x in offset)}]"
        out.append(BodyFrame(label, robot.point_frame(frame, offset), float(radius)))
    return out


__all__ = ["UR_WRISTS", "BodyFrame", "body_frames"]
