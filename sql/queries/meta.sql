-- meta: every key and value of the meta table (schema version, trajectory folder, ...).
SELECT key, value FROM meta
