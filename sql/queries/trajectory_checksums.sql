-- trajectory_checksums: the SHA-256 of the trajectory files of a JSON list of run ids (?).
SELECT run_id, sha256 FROM trajectory_checksums
WHERE run_id IN (SELECT value FROM json_each(?))
