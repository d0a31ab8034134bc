-- query_only_on: the connection refuses every write (a reader's).
PRAGMA query_only = ON
