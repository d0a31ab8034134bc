-- Schema version 4 -> 5: sampled plants and robust scores (docs/results.md), and the clearance
-- margin of a score. The runs, sweeps and scores stored before keep every value; their scores
-- had no margin (0).
ALTER TABLE scores ADD COLUMN margin REAL NOT NULL DEFAULT 0.0;
CREATE TABLE plant_samples (
    scenario_hash    TEXT PRIMARY KEY REFERENCES scenarios (scenario_hash),
    nominal_hash     TEXT NOT NULL REFERENCES scenarios (scenario_hash),
    seed             INTEGER NOT NULL CHECK (seed >= 0),
    sample           INTEGER NOT NULL CHECK (sample >= 0),
    uncertainty_json TEXT NOT NULL
) WITHOUT ROWID;
CREATE INDEX plant_samples_by_nominal ON plant_samples (nominal_hash);
CREATE TABLE robust_scores (
    scenario_hash   TEXT NOT NULL REFERENCES scenarios (scenario_hash),
    r_o             REAL NOT NULL,
    k1              REAL NOT NULL,
    k2              REAL NOT NULL,
    nominal_run_id  TEXT REFERENCES runs (run_id),
    samples         INTEGER NOT NULL CHECK (samples >= 0),
    safe_fraction   REAL NOT NULL,
    good_fraction   REAL NOT NULL,
    worst_clearance REAL,
    cvar_clearance  REAL,
    mean_effort     REAL,
    mean_track_sep  REAL,
    robust_safe     INTEGER NOT NULL CHECK (robust_safe IN (0, 1)),
    robust_good     INTEGER NOT NULL CHECK (robust_good IN (0, 1)),
    score           REAL NOT NULL,
    alpha           REAL NOT NULL,
    margin          REAL NOT NULL,
    cvar_level      REAL NOT NULL,
    effort          TEXT NOT NULL,
    safety          TEXT NOT NULL CHECK (safety IN ('ee', 'arm', 'mesh')),
    scored_at       TEXT NOT NULL,
    PRIMARY KEY (scenario_hash, r_o, k1, k2)
) WITHOUT ROWID;
UPDATE meta SET value = '5' WHERE key = 'schema_version';
