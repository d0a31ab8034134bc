-- schema_probe: reads the schema, so a damaged or unreadable file fails here.
SELECT count(*) FROM sqlite_master
