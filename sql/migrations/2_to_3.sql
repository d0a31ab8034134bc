-- Schema version 2 -> 3: the feature values of the scenarios of a scenario family
-- (docs/results.md). A database of version 2 holds no family, so the table starts empty.
CREATE TABLE scenario_features (
    scenario_hash TEXT NOT NULL REFERENCES scenarios (scenario_hash),
    name          TEXT NOT NULL,
    value         REAL NOT NULL,
    position      INTEGER NOT NULL CHECK (position >= 0),
    PRIMARY KEY (scenario_hash, name)
) WITHOUT ROWID;
UPDATE meta SET value = '3' WHERE key = 'schema_version';
