-- insert_score: one run's score (run_id, score, effort, normalise, scored_at, safety, margin).
INSERT INTO scores (run_id, score, effort, normalise, scored_at, safety, margin)
VALUES (?, ?, ?, ?, ?, ?, ?)
