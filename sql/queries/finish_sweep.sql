-- finish_sweep: mark a sweep (id, the second ?) finished at a time (the first ?).
UPDATE sweeps SET finished_at = ? WHERE id = ?
