"""A fixed gain pair and what the safety filter needs with it, as a small file for a controller.

The filter keeps every protected sphere i (centre p_i, radius r_i) out of every obstacle j
(centre c_j, radius r_j) through the barrier h_ij = |p_i − c_j|² − (r_i + r_j + r_pad)² and
the exponential CBF condition ḧ + κ2 ḣ + κ1 h ≥ 0 (:mod:`cbfsweep.core.barriers`). The file
(:class:`GainFile`, JSON) holds κ1, κ2, r_pad, r_ee, the end-effector frame and the protected
spheres (the end-effector sphere of radius r_ee at ``frame`` first, then those of
``bodies``), the robot's joints and those held at τ_qp = 0 (as the simulator holds them) and
the hash of the scenario they come from. The scenario is checked against its robot first (the
frames exist). The obstacles are the controller's own (it sees them); they are not in the
file.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ..core.bodies import builtin_bodies, robot_name
from ..core.config import Scenario, scenario_hash
from ..core.simulate import Simulator
from ..exceptions import ConfigError
from ..results.json_files import check_shape, read_json_file

#: The file's ``format`` and ``format_version``.
GAINS_FORMAT = "cbfsweep-gains"
GAINS_FORMAT_VERSION = 1
#: Suffixes of a gain file (JSON only: no YAML writer is a dependency; a YAML 1.2 reader
#: reads JSON as it is).
GAINS_SUFFIXES = (".json",)
#: Units of the file's numbers, written into it.
UNITS = {"k1": "1/s^2", "k2": "1/s", "r_pad": "m", "r_ee": "m", "offset": "m", "radius": "m"}
#: The JSON types of the file's fields (:func:`cbfsweep.results.json_files.check_shape`).
GAINS_SHAPE = {
    "format": "string",
    "format_version": "integer",
    "k1": "number",
    "k2": "number",
    "r_pad": "number",
    "r_ee": "number",
    "frame": "string",
    "bodies": [{"frame": "string", "offset": ["number"], "radius": "number"}],
    "robot": "string?",
    "joints": ["string"],
    "locked_joints": ["string"],
    "torque_limits": "boolean",
    "scenario_hash": "string",
    "barrier": "string",
    "units": {"*": "string"},
}
BARRIER = "h = |p_i - c_j|^2 - (r_i + r_j + r_pad)^2; hdd + k2 hd + k1 h >= 0"


@dataclass(frozen=True)
class GainFile:
    """One gain pair and the filter's geometry, as a controller reads it.

    Attributes:
        k1: κ1 [1/s²], > 0.
        k2: κ2 [1/s], > 0.
        r_pad: Padding of the barrier [m].
        r_ee: Radius of the end-effector sphere [m].
        frame: The end-effector frame.
        bodies: The protected spheres, ``{"frame", "offset" [m] (3,), "radius" [m]}`` each,
            the end-effector sphere first.
        robot: ``ur10``, ``ur5``, ``panda``, or None for a URDF of another robot.
        joints: The robot's joints in velocity order (the order of τ).
        locked_joints: The joints held at τ_qp = 0 (the filter does not move them).
        torque_limits: The filter also keeps the URDF effort limits.
        scenario_hash: Hash of the scenario the gains are for.
    """

    k1: float
    k2: float
    r_pad: float
    r_ee: float
    frame: str
    bodies: tuple[dict[str, Any], ...]
    robot: str | None
    joints: tuple[str, ...]
    locked_joints: tuple[str, ...]
    torque_limits: bool
    scenario_hash: str

    def __post_init__(self) -> None:
        for name in ("k1", "k2"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(
                    f"{{{name}}} must be a number, got {value!r}", field=name, value=value
                )
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(
                    f"{{{name}}} must be finite and > 0, got {value!r}", field=name, value=value
                )

    def as_dict(self) -> dict[str, Any]:
        """The file's JSON object, with its format, the barrier and the units."""
        values = asdict(self)
        values["bodies"] = [dict(body) for body in self.bodies]
        values["joints"], values["locked_joints"] = list(self.joints), list(self.locked_joints)
        return {
            "format": GAINS_FORMAT,
            "format_version": GAINS_FORMAT_VERSION,
            **values,
            "barrier": BARRIER,
            "units": dict(UNITS),
        }

    def text(self) -> str:
        """The file's content (JSON, one trailing newline)."""
        return json.dumps(self.as_dict(), indent=2, allow_nan=False) + "\n"


def protected_spheres(scenario: Scenario, robot: str | None) -> tuple[dict[str, Any], ...]:
    """The spheres the filter of ``scenario`` protects on ``robot`` (a builtin name, or None),
    the end-effector sphere first: ``{"frame", "offset" [m] (3,), "radius" [m]}`` each.

    Raises:
        ConfigError: ``bodies = "arm"`` for a robot without a builtin sphere model.
    """
    out: list[dict[str, Any]] = [
        {"frame": scenario.frame, "offset": [0.0, 0.0, 0.0], "radius": float(scenario.r_ee)}
    ]
    if scenario.bodies == "ee":
        return tuple(out)
    if scenario.bodies == "arm":
        name = robot
        if name is None:
            raise ConfigError(
                "bodies = 'arm' needs a robot with a builtin sphere model (ur10, ur5, panda)"
            )
        spheres = [(s.frame, s.offset, s.radius) for s in builtin_bodies(name)]
    else:
        assert not isinstance(scenario.bodies, str)
        spheres = [(b.frame, b.offset, b.radius) for b in scenario.bodies]
    for frame, offset, radius in spheres:
        out.append({"frame": frame, "offset": [float(x) for x in offset], "radius": float(radius)})
    return tuple(out)


def gain_file(k1: float, k2: float, scenario: Scenario) -> GainFile:
    """The gain file of (κ1, κ2) in ``scenario``.

    Raises:
        ConfigError: A gain that is not a finite number > 0; a scenario its robot refuses
            (a frame it does not have, an unknown locked joint, ``bodies = "arm"`` without a
            builtin sphere model).
    """
    simulator = Simulator(scenario)  # builds the robot and checks the scenario against it
    names = simulator.robot.joint_names
    robot = scenario.robot or robot_name(simulator.robot.urdf_path)
    return GainFile(
        k1=k1,
        k2=k2,
        r_pad=float(scenario.r_pad),
        r_ee=float(scenario.r_ee),
        frame=scenario.frame,
        bodies=protected_spheres(scenario, robot),
        robot=robot,
        joints=tuple(names),
        locked_joints=tuple(names[i] for i in simulator.locked),
        torque_limits=bool(scenario.torque_limits),
        scenario_hash=scenario_hash(scenario),
    )


def read_gain_file(path: Path | str) -> GainFile:
    """A file written from :meth:`GainFile.text`.

    Raises:
        ConfigError: Missing, not JSON, another format or version, or a field of another type.
    """
    values = read_json_file(path)
    source = str(path)
    check_shape(values, GAINS_SHAPE, source=source)
    if values["format"] != GAINS_FORMAT or values["format_version"] != GAINS_FORMAT_VERSION:
        raise ConfigError(
            f"{source}: not a {GAINS_FORMAT} file of version {GAINS_FORMAT_VERSION} "
            f"({values['format']!r}, version {values['format_version']!r})"
        )
    return GainFile(
        k1=values["k1"],
        k2=values["k2"],
        r_pad=values["r_pad"],
        r_ee=values["r_ee"],
        frame=values["frame"],
        bodies=tuple(values["bodies"]),
        robot=values["robot"],
        joints=tuple(values["joints"]),
        locked_joints=tuple(values["locked_joints"]),
        torque_limits=values["torque_limits"],
        scenario_hash=values["scenario_hash"],
    )


__all__ = [
    "GAINS_FORMAT",
    "GAINS_FORMAT_VERSION",
    "GAINS_SUFFIXES",
    "GainFile",
    "gain_file",
    "protected_spheres",
    "read_gain_file",
]
