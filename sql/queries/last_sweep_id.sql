-- last_sweep_id: the id of the newest sweep.
SELECT max(id) FROM sweeps
