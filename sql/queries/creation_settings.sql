-- creation_settings: a database being created: the rollback journal (at COMMIT every page is
-- in the file itself, none waits in a -wal for a checkpoint), a sync at every commit.
PRAGMA journal_mode = DELETE;
PRAGMA synchronous = FULL;
