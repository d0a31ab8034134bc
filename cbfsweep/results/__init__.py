"""The results: the database, its records, trajectories, lock and atomic files, the scores and
the ranking. The only layer that holds SQL or touches a database connection; it takes only the
configuration and the run records from :mod:`cbfsweep.core`, never the simulator
(docs/architecture.md)."""
