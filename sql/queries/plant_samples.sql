-- plant_samples: every sampled plant's scenario, with the scenario it was drawn around and its
-- [scenario.plant] (the stored scenario's JSON; the caller reads its plant).
SELECT p.scenario_hash, p.nominal_hash, p.seed, p.sample, p.uncertainty_json, s.scenario_json
FROM plant_samples AS p
JOIN scenarios AS s ON s.scenario_hash = p.scenario_hash
ORDER BY p.nominal_hash, p.seed, p.sample;
