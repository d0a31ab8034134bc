-- Schema version 3 -> 4: the SHA-256 of each run's trajectory file (docs/results.md). The runs
-- stored before have no row, and their files are checked by their Parquet footer as before; a
-- run written again (a re-simulation) gets its row.
CREATE TABLE trajectory_checksums (
    run_id TEXT PRIMARY KEY REFERENCES runs (run_id),
    sha256 TEXT NOT NULL CHECK (length(sha256) = 64)
) WITHOUT ROWID;
UPDATE meta SET value = '4' WHERE key = 'schema_version';
