-- feature_table: 1 when the database has the scenario_features table (schema version 3; a
-- database of version 1 or 2 read as it is has none), else 0.
SELECT count(*) AS n
FROM sqlite_master
WHERE type = 'table' AND name = 'scenario_features';
