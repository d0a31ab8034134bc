-- query_only_off: the connection may write (a reader's in-memory TEMP views of an older schema).
PRAGMA query_only = OFF
