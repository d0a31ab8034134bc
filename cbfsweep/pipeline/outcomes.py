"""What the sweep engine reports: where a call is (:class:`SweepProgress`, to a progress
callback), what :func:`~cbfsweep.pipeline.sweep.execute` did (:class:`Evaluation`) and what a
grid sweep did (:class:`SweepSummary`, :func:`~cbfsweep.pipeline.sweep.sweep_grid`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..results.store import STATUSES


@dataclass(frozen=True)
class SweepProgress:
    """Where an :func:`~cbfsweep.pipeline.sweep.execute` call is, passed to its ``progress``
    callback.

    Attributes:
        total: Distinct runs asked for.
        reused: Of those, already stored when the call started (not simulated again).
        to_run: Runs to simulate in this call (total − reused).
        simulated: Runs simulated and handed to the store so far in this call.
        counts: Runs per status so far, reused ones included (keys: :data:`STATUSES`).
    """

    total: int
    reused: int
    to_run: int
    simulated: int
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def good(self) -> int:
        return self.counts.get("good", 0)

    @property
    def collided(self) -> int:
        return self.counts.get("collided", 0)

    @property
    def stalled(self) -> int:
        return self.counts.get("stalled", 0)

    @property
    def failed(self) -> int:
        """Runs that raised or diverged."""
        return self.counts.get("failed", 0) + self.counts.get("diverged", 0)


ProgressCallback = Callable[[SweepProgress], None]


@dataclass(frozen=True)
class SweepSummary:
    """What :func:`~cbfsweep.pipeline.sweep.sweep_grid` did.

    Attributes:
        sweep_id: The ``sweeps`` row (the finished one when there was nothing to do).
        grid: Grid name.
        total: Distinct runs of the grid.
        reused: Runs already stored before this call.
        simulated: Runs simulated by this call.
        counts: Runs of the grid per status.
        wall_time_s: Duration of the call [s].
        nothing_to_do: Every run was stored and the same sweep had finished before.
    """

    sweep_id: int
    grid: str
    total: int
    reused: int
    simulated: int
    counts: dict[str, int]
    wall_time_s: float
    nothing_to_do: bool

    def as_dict(self) -> dict[str, Any]:
        return {
            "sweep_id": self.sweep_id,
            "grid": self.grid,
            "total": self.total,
            "reused": self.reused,
            "simulated": self.simulated,
            **{status: self.counts.get(status, 0) for status in STATUSES},
            "wall_time_s": self.wall_time_s,
            "runs_per_s": (
                self.simulated / self.wall_time_s
                if self.simulated and self.wall_time_s > 0
                else None
            ),
            "nothing_to_do": self.nothing_to_do,
        }


@dataclass(frozen=True)
class Evaluation:
    """What :func:`~cbfsweep.pipeline.sweep.execute` did.

    Attributes:
        sweep_id: The sweep the runs are attached to.
        rows: The stored ``runs`` row of every spec of the plan, in order.
        reused: Distinct runs already stored when the call started.
        simulated: Runs simulated by this call.
        nothing_to_do: The sweep was finished before and every run stored: nothing written.
    """

    sweep_id: int
    rows: list[dict[str, Any]]
    reused: int
    simulated: int
    nothing_to_do: bool = False
