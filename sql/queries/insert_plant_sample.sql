-- insert_plant_sample: a sampled plant's scenario (scenario_hash, nominal_hash, seed, sample,
-- uncertainty_json); storing the same sample again changes nothing.
INSERT OR IGNORE INTO plant_samples (scenario_hash, nominal_hash, seed, sample, uncertainty_json)
VALUES (?, ?, ?, ?, ?)
