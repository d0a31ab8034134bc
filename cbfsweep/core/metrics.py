"""The record of one run: its metrics, its trajectory's columns and units (no Pinocchio here).

What a run produces, shared by the simulator that computes it and the results layer that stores
it, so that reading a database never loads the dynamics. The trajectory columns come from the
robot's joint count ``nv``: ``t``, ``q_0..q_{nv-1}``, ``v_*``, ``tau_*``, ``tau_qp_*``, the
end-effector position ``p_ee_*``, the desired one ``p_d_*`` and the barrier value ``h``
(docs/results.md).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from .config import RunSpec

Array = npt.NDArray[np.float64]

#: Per-joint column groups of a trajectory, with their units.
JOINT_GROUPS: tuple[tuple[str, str], ...] = (
    ("q", "rad"),
    ("v", "rad/s"),
    ("tau", "N·m"),
    ("tau_qp", "N·m"),
)
#: The columns after the joint groups, with their units.
POINT_COLUMNS: tuple[tuple[str, str], ...] = (
    *((f"p_ee_{a}", "m") for a in "xyz"),
    *((f"p_d_{a}", "m") for a in "xyz"),
    ("h", "m²"),
)


def trajectory_units(nv: int) -> dict[str, str]:
    """Every column of an ``nv``-joint arm's trajectory, in order, with its SI unit."""
    if isinstance(nv, bool) or not isinstance(nv, int) or nv < 1:
        raise ValueError(f"a robot has at least one joint, got nv = {nv!r}")
    units = {"t": "s"}
    for group, unit in JOINT_GROUPS:
        units.update({f"{group}_{i}": unit for i in range(nv)})
    units.update(POINT_COLUMNS)
    return units


def trajectory_columns(nv: int) -> tuple[str, ...]:
    """Names of the columns of an ``nv``-joint arm's trajectory, in order."""
    return tuple(trajectory_units(nv))


#: The columns of a 6-joint arm (the UR10 of the paper).
TRAJECTORY_COLUMNS: tuple[str, ...] = trajectory_columns(6)
#: Their units (also stored in each Parquet file's metadata).
TRAJECTORY_UNITS: dict[str, str] = trajectory_units(6)


#: A run whose joints reach this many times their URDF velocity limits has diverged, finite
#: state or not. The paper's runs stay below 2.4 (the elbow during avoidance) and the Panda's
#: light fingers, flung by the closed-form filter, reach about 140 in runs that end at the
#: goal. A step that has lost the dynamics (κd·dt past 2) grows the velocities by a constant
#: factor per step up to about 2e3, then to 1e17 and past 1e300 within 20 steps; a run that
#: ends in that stretch is still finite.
DIVERGED_VELOCITY_RATIO = 500.0


def diverged(finite: bool, max_velocity_ratio: float) -> bool:
    """Whether a run diverged: its state stopped being finite, or its joints went faster than
    :data:`DIVERGED_VELOCITY_RATIO` times their URDF velocity limits. A ratio that is NaN or
    infinite with a finite state (a joint whose URDF limit is 0) does not count."""
    return not finite or (math.isfinite(max_velocity_ratio)
                          and max_velocity_ratio > DIVERGED_VELOCITY_RATIO)  # fmt: skip


@dataclass(frozen=True)
class Metrics:
    """Scalar results of one run (names are part of the interface; see docs/scoring.md).

    Attributes:
        min_clearance: min |p_ee − p_o| − r_o − r_ee over the run [m].
        collided: min_clearance < 0.
        min_h: min of h over the run [m²].
        end_error: |p_ee(T_end) − p_d(T_end)| [m].
        reached: end_error ≤ reach_tol.
        finite: The state stayed finite to the end.
        good_run: not collided and reached and not :attr:`diverged`.
        ctrl_effort: Σ_k Σ_i |τ_i|·dt [N·m·s], the paper's RunCtrl.
        ctrl_effort_dyn: Σ_k Σ_i |τ_i − G_i(q)|·dt [N·m·s], effort beyond holding gravity.
        track_sep: Σ_k |p_ee − p_d|·dt [m·s], the paper's RunTsep.
        qp_active_fraction: Share of steps where the filter changed the torque.
        qp_failures: Steps where no solver satisfied the QP (nominal torque applied).
        qp_first_failure_t: Time of the first failure [s], or NaN.
        max_velocity_ratio: max_k,i |q̇_i| / URDF velocity limit.
        max_effort_ratio: max_k,i |τ_i| / URDF effort limit.
        steps: Control steps simulated.
        wall_time_s: Wall-clock time of the run [s].
        min_clearance_arm: min over body spheres i, obstacles j and steps of
            |p_i − c_j| − r_i − r_j [m] (the end-effector sphere is body 0, so this is at most
            ``min_clearance``).
        collided_arm: min_clearance_arm < 0.
        closest_body: The body sphere of min_clearance_arm (its frame, and offset if any).
        closest_obstacle: The obstacle of min_clearance_arm (0 is the swept one).
        min_clearance_mesh: min over every step's state of the signed distance from the URDF
            collision meshes of the protected links to every obstacle [m] (the compiled
            point-triangle minimum of :mod:`cbfsweep.core.kernel.mesh`; negative: a mesh
            enters an obstacle); NaN where not computed (a robot without a builtin model).
    """

    min_clearance: float
    collided: bool
    min_h: float
    end_error: float
    reached: bool
    finite: bool
    good_run: bool
    ctrl_effort: float
    ctrl_effort_dyn: float
    track_sep: float
    qp_active_fraction: float
    qp_failures: int
    qp_first_failure_t: float
    max_velocity_ratio: float
    max_effort_ratio: float
    steps: int
    wall_time_s: float
    min_clearance_arm: float = math.nan
    collided_arm: bool = False
    closest_body: str = ""
    closest_obstacle: int = 0
    min_clearance_mesh: float = math.nan

    @property
    def diverged(self) -> bool:
        """The state stopped being finite, or the joints passed :data:`DIVERGED_VELOCITY_RATIO`
        times their velocity limits (:func:`diverged`)."""
        return diverged(self.finite, self.max_velocity_ratio)

    @property
    def outcome(self) -> str:
        """``diverged`` (decided first: a run that blew up is not a collision), ``collided``,
        ``stalled`` (safe but did not reach) or ``good``."""
        if self.diverged:
            return "diverged"
        if self.collided:
            return "collided"
        if not self.reached:
            return "stalled"
        return "good"

    def as_dict(self) -> dict[str, Any]:
        """Plain dict of the metrics (JSON-able; NaN stays NaN)."""
        return asdict(self)


#: The engines that simulate a run: the compiled kernel (the default wherever it covers the
#: scenario) and the Pinocchio reference loop (named QP solvers, effort limits, other joints).
KERNEL = "kernel"
REFERENCE = "reference"
ENGINES = (KERNEL, REFERENCE)


@dataclass(frozen=True)
class RunResult:
    """A finished run: what was run, its metrics and its logged trajectory.

    Attributes:
        run_id: Content-derived id (scenario, solver, r_o, k1, k2).
        spec: The swept parameters.
        solver: The QP path that ran (after resolving ``auto``).
        metrics: Scalar results.
        trajectory: Samples every ``log_dt``, shape (n_log, len(columns)).
        columns: Names of the trajectory's columns (:func:`trajectory_columns` of the robot).
        engine: What simulated it: :data:`KERNEL` (the compiled run of
            :mod:`cbfsweep.core.kernel`) or :data:`REFERENCE` (the Pinocchio loop).
    """

    run_id: str
    spec: RunSpec
    solver: str
    metrics: Metrics
    trajectory: Array
    columns: tuple[str, ...] = field(default=TRAJECTORY_COLUMNS)
    engine: str = REFERENCE

    def trajectory_columns(self) -> dict[str, Array]:
        """The trajectory as named columns."""
        return {name: self.trajectory[:, i] for i, name in enumerate(self.columns)}


__all__ = [
    "DIVERGED_VELOCITY_RATIO",
    "ENGINES",
    "KERNEL",
    "REFERENCE",
    "TRAJECTORY_COLUMNS",
    "TRAJECTORY_UNITS",
    "Metrics",
    "RunResult",
    "diverged",
    "trajectory_columns",
    "trajectory_units",
]
