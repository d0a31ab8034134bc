-- Schema version 1 -> 2: the whole-arm safety metrics of each run, and the safety rule a
-- score was computed with (docs/results.md).
-- Runs stored by version 1 keep NULL in these columns (their run ids belong to simulation
-- version 2, so a sweep resumed in this database simulates its runs anew with every metric).
ALTER TABLE runs ADD COLUMN min_clearance_arm REAL;
ALTER TABLE runs ADD COLUMN collided_arm INTEGER CHECK (collided_arm IN (0, 1));
ALTER TABLE runs ADD COLUMN closest_body TEXT;
ALTER TABLE runs ADD COLUMN closest_obstacle INTEGER;
ALTER TABLE runs ADD COLUMN min_clearance_mesh REAL;
ALTER TABLE scores ADD COLUMN safety TEXT NOT NULL DEFAULT 'ee'
    CHECK (safety IN ('ee', 'arm', 'mesh'));
UPDATE meta SET value = '2' WHERE key = 'schema_version';
