-- scenario_features: the feature values of every scenario of a family (schema version 3),
-- one row per (scenario, feature column); columns are ordered by position, then name.
SELECT scenario_hash, name, value, position
FROM scenario_features
ORDER BY scenario_hash, position, name;
