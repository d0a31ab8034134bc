-- writer_settings: a writing connection's settings: foreign keys enforced, the write-ahead
-- log (readers read while one process writes), a sync at each checkpoint, not each commit.
PRAGMA foreign_keys = ON;
PRAGMA journal_mode = WAL;
PRAGMA synchronous = NORMAL;
