-- link_run: record that a run (run_id) belongs to a sweep (sweep_id) too.
INSERT OR IGNORE INTO sweep_runs (sweep_id, run_id) VALUES (?, ?)
