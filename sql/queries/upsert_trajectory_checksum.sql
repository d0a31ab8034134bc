-- upsert_trajectory_checksum: the SHA-256 of a run's trajectory file as now written.
INSERT INTO trajectory_checksums (run_id, sha256) VALUES (?, ?)
ON CONFLICT (run_id) DO UPDATE SET sha256 = excluded.sha256
