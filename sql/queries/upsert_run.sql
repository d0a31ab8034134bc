-- upsert_run: store a run; a stored one is replaced only by a retry of a failed one.
-- {columns}, {values} (:name of each) and {updates} are filled in by Store from RUN_COLUMNS.
INSERT INTO runs ({columns}) VALUES ({values})
ON CONFLICT (run_id) DO UPDATE SET {updates}
WHERE runs.status = 'failed' AND excluded.status <> 'failed'
