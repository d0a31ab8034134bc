-- scenario_hashes: the scenarios the runs of the database were simulated with, most runs first.
-- A sampled plant's scenario (plant_samples) is not one: its runs are samples of its nominal
-- scenario's (sample_runs).
SELECT scenario_hash, COUNT(*) AS runs
FROM runs
WHERE scenario_hash NOT IN (SELECT scenario_hash FROM plant_samples)
GROUP BY scenario_hash
ORDER BY runs DESC, scenario_hash;
