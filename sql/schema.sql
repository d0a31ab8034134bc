-- cbfsweep results database, schema version 5 (versions 1 to 4 are upgraded by
-- sql/migrations/1_to_2.sql, ..., 4_to_5.sql at a writer's first write, and read as they are).
-- The single source of truth for the tables: cbfsweep.store applies this file to a new
-- database and checks `meta` when it opens one. Columns and units: docs/results.md.
-- A change to any table is a new schema_version.

CREATE TABLE meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
INSERT INTO meta (key, value) VALUES ('application_id', 'cbfsweep');
INSERT INTO meta (key, value) VALUES ('schema_version', '5');
-- The folder of the Parquet trajectories beside the database ({name} = the database's file
-- name, so x.sqlite and x.db never share one). A database without this row (made before it
-- existed) uses the database's name with the suffix .parquet; the row adds no table, so the
-- schema version is unchanged.
INSERT INTO meta (key, value) VALUES ('trajectory_dir', '{name}-trajectories');

-- Every scenario a run was simulated with, by content hash (config.scenario_hash).
CREATE TABLE scenarios (
    scenario_hash TEXT PRIMARY KEY,
    scenario_json TEXT NOT NULL
);

-- One row per `cbfsweep run` (or per search); rerunning an interrupted sweep resumes its row
-- (finished_at stays NULL until every run is stored). The runs it simulated have
-- runs.sweep_id = id; sweep_runs lists the runs it simulated or reused.
CREATE TABLE sweeps (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    grid_name     TEXT NOT NULL,
    grid_json     TEXT NOT NULL,
    scenario_hash TEXT NOT NULL REFERENCES scenarios (scenario_hash),
    scenario_json TEXT NOT NULL,
    solver        TEXT NOT NULL,
    packages_json TEXT NOT NULL,
    git_revision  TEXT,
    machine       TEXT NOT NULL,
    backend       TEXT NOT NULL,
    jobs          INTEGER NOT NULL,
    n_runs        INTEGER NOT NULL CHECK (n_runs >= 0),
    started_at    TEXT NOT NULL,
    finished_at   TEXT
);

-- One row per distinct run (content-derived run_id); shared by every sweep that contains it.
-- Metric columns are NULL for a run with status 'failed' (and NULL stands for NaN).
CREATE TABLE runs (
    run_id             TEXT PRIMARY KEY,
    sweep_id           INTEGER NOT NULL REFERENCES sweeps (id),
    scenario_hash      TEXT NOT NULL REFERENCES scenarios (scenario_hash),
    solver             TEXT NOT NULL,
    r_o                REAL NOT NULL CHECK (r_o > 0),
    k1                 REAL NOT NULL CHECK (k1 > 0),
    k2                 REAL NOT NULL CHECK (k2 > 0),
    status             TEXT NOT NULL
        CHECK (status IN ('good', 'collided', 'stalled', 'diverged', 'failed')),
    error              TEXT,
    min_clearance      REAL,
    collided           INTEGER CHECK (collided IN (0, 1)),
    min_h              REAL,
    end_error          REAL,
    reached            INTEGER CHECK (reached IN (0, 1)),
    finite             INTEGER CHECK (finite IN (0, 1)),
    good_run           INTEGER NOT NULL CHECK (good_run IN (0, 1)),
    ctrl_effort        REAL,
    ctrl_effort_dyn    REAL,
    track_sep          REAL,
    qp_active_fraction REAL,
    qp_failures        INTEGER,
    qp_first_failure_t REAL,
    max_velocity_ratio REAL,
    max_effort_ratio   REAL,
    steps              INTEGER,
    wall_time_s        REAL,
    created_at         TEXT NOT NULL,
    -- schema version 2: whole-arm safety (NULL in runs stored by version 1)
    min_clearance_arm  REAL,
    collided_arm       INTEGER CHECK (collided_arm IN (0, 1)),
    closest_body       TEXT,
    closest_obstacle   INTEGER,
    min_clearance_mesh REAL
);
CREATE INDEX runs_by_gains ON runs (scenario_hash, r_o, k1, k2);
CREATE INDEX runs_by_status ON runs (status);

-- Which runs belong to which sweep (a run reused by a later sweep is linked to it too).
CREATE TABLE sweep_runs (
    sweep_id INTEGER NOT NULL REFERENCES sweeps (id),
    run_id   TEXT NOT NULL REFERENCES runs (run_id),
    PRIMARY KEY (sweep_id, run_id)
) WITHOUT ROWID;
CREATE INDEX sweep_runs_by_run ON sweep_runs (run_id);

-- The normalised score of a run (written by the scoring step, see docs/scoring.md).
CREATE TABLE scores (
    run_id    TEXT PRIMARY KEY REFERENCES runs (run_id),
    score     REAL NOT NULL,
    effort    TEXT NOT NULL,
    normalise TEXT NOT NULL,
    scored_at TEXT NOT NULL,
    -- schema version 2: which collision makes a run not good (score --safety ee|arm|mesh)
    safety    TEXT NOT NULL DEFAULT 'ee' CHECK (safety IN ('ee', 'arm', 'mesh')),
    -- schema version 5: the clearance a good run needs [m] (score --margin; 0: none)
    margin    REAL NOT NULL DEFAULT 0.0
);

-- schema version 3: the feature values of a scenario that is a point of a scenario family
-- (a grid with [grid.scenario] axes, docs/grids.md): one row per (scenario, feature column).
-- A value is a field of the scenario, so it is the same in every family that sweeps it.
-- position orders the columns (the axis order of the grid that stored it).
CREATE TABLE scenario_features (
    scenario_hash TEXT NOT NULL REFERENCES scenarios (scenario_hash),
    name          TEXT NOT NULL,
    value         REAL NOT NULL,
    position      INTEGER NOT NULL CHECK (position >= 0),
    PRIMARY KEY (scenario_hash, name)
) WITHOUT ROWID;

-- schema version 4: the SHA-256 of each run's trajectory file as it was written (hex), so a
-- file whose content changed later (a damaged page, another run's file copied over it) is
-- found, never served, and simulated again. A run stored by an earlier version has no row: its
-- file is checked by the run id in its Parquet footer only.
CREATE TABLE trajectory_checksums (
    run_id TEXT PRIMARY KEY REFERENCES runs (run_id),
    sha256 TEXT NOT NULL CHECK (length(sha256) = 64)
) WITHOUT ROWID;

-- schema version 5: the sampled plants of a sampled sweep (`cbfsweep run --samples N --seed S`,
-- docs/scenario.md "Uncertainty"): one row per scenario whose [scenario.plant] is sample
-- `sample` of `seed` drawn around the scenario `nominal_hash` from the [uncertainty] table
-- `uncertainty_json`. Its runs are the samples of the gain pairs of the nominal scenario.
CREATE TABLE plant_samples (
    scenario_hash    TEXT PRIMARY KEY REFERENCES scenarios (scenario_hash),
    nominal_hash     TEXT NOT NULL REFERENCES scenarios (scenario_hash),
    seed             INTEGER NOT NULL CHECK (seed >= 0),
    sample           INTEGER NOT NULL CHECK (sample >= 0),
    uncertainty_json TEXT NOT NULL
) WITHOUT ROWID;
CREATE INDEX plant_samples_by_nominal ON plant_samples (nominal_hash);

-- schema version 5: the robust score of a gain pair (`cbfsweep score --robust`,
-- docs/scoring.md): one row per (nominal scenario, r_o, k1, k2) with its samples' summary.
-- Written again as a whole by every `score --robust`.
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
