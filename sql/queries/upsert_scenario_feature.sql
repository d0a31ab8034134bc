-- upsert_scenario_feature: a family point's feature value (hash, name, value, position);
-- a stored one is rewritten only if it differs.
INSERT INTO scenario_features (scenario_hash, name, value, position)
VALUES (?, ?, ?, ?) ON CONFLICT (scenario_hash, name) DO UPDATE SET
value = excluded.value, position = excluded.position
WHERE value IS NOT excluded.value OR position IS NOT excluded.position
