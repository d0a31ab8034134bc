-- replace_run: store a run whose stored trajectory file was missing or another run's;
-- it replaces the stored row unless it failed. {columns}, {values}, {updates}: as upsert_run.
INSERT INTO runs ({columns}) VALUES ({values})
ON CONFLICT (run_id) DO UPDATE SET {updates}
WHERE excluded.status <> 'failed'
