"""The parent's side of storing: records collected and written in batches, one transaction
each (:class:`BatchWriter`); the parent process is the database's only writer."""

from __future__ import annotations

import time

from ..results.store import RunRecord, Store


class BatchWriter:
    """Collects records and stores them, one transaction per batch.

    A batch is flushed when it holds ``batch_max`` records or its oldest record waited
    ``commit_every`` seconds, at the end of a task of more than one run (:meth:`task_done`:
    the next task may take long, or never end, as one a lost worker holds), and on
    :meth:`flush` (end of the call or an interruption). Tasks of one run are committed by
    the first two rules only, so that a sweep of single runs does not commit every run.
    """

    def __init__(self, store: Store, sweep_id: int, commit_every: float, batch_max: int) -> None:
        self.store, self.sweep_id = store, sweep_id
        self.commit_every, self.batch_max = commit_every, batch_max
        self.batch: list[RunRecord] = []
        self.oldest = 0.0

    def add(self, record: RunRecord) -> None:
        if not self.batch:
            self.oldest = time.monotonic()
        self.batch.append(record)
        if len(self.batch) >= self.batch_max or time.monotonic() - self.oldest >= self.commit_every:
            self.flush()

    def task_done(self, runs: int) -> None:
        """A task of ``runs`` runs has had all its records added: flush if it had more than
        one run, or if a flush is due."""
        if runs > 1 or (self.batch and time.monotonic() - self.oldest >= self.commit_every):
            self.flush()

    def flush(self) -> None:
        if self.batch:
            batch, self.batch = self.batch, []
            self.store.write_results(batch, self.sweep_id)
