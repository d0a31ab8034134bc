"""Oracle mode: answer proposals from an existing sweep instead of simulating.

A proposal (κ1, κ2) at radius r_o is answered by the run of the sweep at the same r_o whose
gains are nearest in log-κ space,

    argmin over grid runs of (ln κ1 − ln K1)² + (ln κ2 − ln K2)²,

ties going to the smaller K1, then K2. The radius must be one of the sweep's (no
interpolation across radii). Every run of that radius counts, failed ones included (score 0),
which is also how :meth:`GridOracle.grid_scores` scores the grid: normalised over all grid runs
of the radius, the scoring a full sweep gets, so a search's regret is measured on the same scale.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..exceptions import ConfigError
from ..results.score import (
    RADIUS_TOLERANCE,
    check_effort,
    good_mask,
    grid_run_ids,
    normalised_scores,
)
from ..results.store import Store
from . import Gains, RunRow

#: Columns a runs table must have to answer proposals.
ORACLE_COLUMNS = (
    "run_id",
    "r_o",
    "k1",
    "k2",
    "status",
    "good_run",
    "ctrl_effort",
    "ctrl_effort_dyn",
    "track_sep",
)


@dataclass(frozen=True)
class _Radius:
    r_o: float
    rows: pd.DataFrame  # sorted by k1, k2, run_id
    log_k: npt.NDArray[np.float64]  # shape (n, 2)
    answers: tuple[RunRow, ...]  # one per row


class GridOracle:
    """Nearest-grid-point answers from the runs of one scenario and solver of a sweep.

    Args:
        runs: A runs table with at least :data:`ORACLE_COLUMNS`; if it has ``scenario_hash``
            or ``solver`` columns they must hold a single value each (choose before).
    """

    def __init__(self, runs: pd.DataFrame) -> None:
        missing = [c for c in ORACLE_COLUMNS if c not in runs.columns]
        if missing:
            raise ConfigError(f"the runs table lacks column(s) {', '.join(missing)}")
        for column in ("scenario_hash", "solver"):
            if column in runs.columns and runs[column].nunique() > 1:
                raise ConfigError(
                    f"the runs mix {runs[column].nunique()} values of {column} "
                    f"({', '.join(map(str, sorted(runs[column].unique())))}); choose one"
                )
        if runs.empty:
            raise ConfigError("the sweep has no runs to answer from")
        runs = runs.copy()
        runs["good_run"] = good_mask(runs)
        runs = runs.sort_values(["r_o", "k1", "k2", "run_id"], kind="stable")
        self._radii: list[_Radius] = []
        for r_o, part in runs.groupby("r_o", sort=True):
            part = part.reset_index(drop=True)
            log_k = np.log(part[["k1", "k2"]].to_numpy(float))
            answers = tuple(
                RunRow(
                    run_id=str(row["run_id"]),
                    k1=float(row["k1"]),
                    k2=float(row["k2"]),
                    status=str(row["status"]),
                    good_run=bool(row["good_run"]),
                    ctrl_effort=float(row["ctrl_effort"]),
                    ctrl_effort_dyn=float(row["ctrl_effort_dyn"]),
                    track_sep=float(row["track_sep"]),
                    fresh=False,
                )
                for row in part.to_dict("records")
            )
            self._radii.append(_Radius(float(r_o), part, log_k, answers))  # type: ignore[arg-type]

    @classmethod
    def from_store(
        cls, store: Store, scenario_hash: str | None = None, solver: str | None = None
    ) -> GridOracle:
        """The grid runs of a results database, narrowed to one scenario and solver.

        Only grid runs count (:func:`cbfsweep.results.score.grid_run_ids`): runs that only a search
        (``search:…``, off-grid gains) or a validation (``validate:…``, held out) added are
        left out, so the oracle always answers from the grid. ``None`` accepts the only
        scenario (solver) present and refuses a database that holds several.
        """
        grid = grid_run_ids(store)
        runs = store.runs_frame()
        runs = runs[runs["run_id"].isin(grid)]
        if runs.empty:
            raise ConfigError(
                f"{store.path}: no grid sweep with runs to answer from; run `cbfsweep run` first"
            )
        for column, wanted in (("scenario_hash", scenario_hash), ("solver", solver)):
            values = sorted(map(str, runs[column].dropna().unique()))
            if wanted is not None:
                if wanted not in values:
                    raise ConfigError(
                        f"{store.path}: no grid runs with {column} {wanted!r}; "
                        f"available: {', '.join(values) or 'none'}"
                    )
                runs = runs[runs[column] == wanted]
            elif len(values) > 1:
                raise ConfigError(
                    f"{store.path}: the grid runs have {len(values)} values of {column} "
                    f"({', '.join(values)}); choose one ({{scenario_file}} / {{solver}})",
                    field=column,
                    inputs=("scenario_file", "solver"),
                )
        return cls(runs)

    @property
    def radii(self) -> tuple[float, ...]:
        """The sweep's obstacle radii [m], ascending."""
        return tuple(r.r_o for r in self._radii)

    def _radius(self, r_o: float) -> _Radius:
        for radius in self._radii:
            if abs(radius.r_o - r_o) <= RADIUS_TOLERANCE:
                return radius
        raise ConfigError(
            f"r_o = {r_o:g} m is not a radius of the sweep; the oracle answers only at its radii: "
            + ", ".join(f"{r:g}" for r in self.radii)
        )

    def grid_points(self, r_o: float) -> pd.DataFrame:
        """The runs of radius ``r_o`` (sorted by k1, k2)."""
        return self._radius(r_o).rows

    def nearest(self, r_o: float, gains: Gains) -> int:
        """Row index (in :meth:`grid_points`) of the grid run nearest ``gains`` in log-κ."""
        radius = self._radius(r_o)
        target = np.log([gains.k1, gains.k2])
        distance = ((radius.log_k - target) ** 2).sum(axis=1)
        return int(np.argmin(distance))  # rows are sorted, so ties go to the smaller k1, k2

    def locate(self, r_o: float, gains: Gains) -> tuple[str, Gains]:
        """Run id and gains of the grid run that answers ``gains``."""
        answer = self._radius(r_o).answers[self.nearest(r_o, gains)]
        return answer.run_id, Gains(answer.k1, answer.k2)

    def evaluate(self, r_o: float, gains: Sequence[Gains]) -> list[RunRow]:
        """The grid run nearest each proposal (``fresh`` is False: nothing is simulated)."""
        answers = self._radius(r_o).answers
        return [answers[self.nearest(r_o, g)] for g in gains]

    def grid_scores(self, r_o: float, effort: str = "ctrl_effort") -> pd.Series:
        """Score of every grid run of ``r_o``, normalised over all of them; indexed by run_id."""
        rows = self._radius(r_o).rows
        check_effort(effort)
        scores = normalised_scores(
            rows[effort].to_numpy(float),
            rows["track_sep"].to_numpy(float),
            rows["good_run"].to_numpy(bool),
        )
        return pd.Series(scores, index=rows["run_id"].to_numpy(), name="grid_score")
