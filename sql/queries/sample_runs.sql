-- sample_runs: the runs of the sampled plants of one nominal scenario (:nominal_hash; NULL:
-- every one), each with its sample's seed and index, and the nominal scenario's run of the same
-- gains (nominal_run_id, NULL when it was not simulated). Input of the robust score
-- (cbfsweep/results/robust.py, docs/scoring.md).
SELECT
    p.nominal_hash,
    p.seed,
    p.sample,
    r.run_id,
    r.r_o,
    r.k1,
    r.k2,
    r.status,
    r.good_run,
    r.collided,
    r.min_clearance,
    r.min_clearance_arm,
    r.collided_arm,
    r.min_clearance_mesh,
    r.ctrl_effort,
    r.ctrl_effort_dyn,
    r.track_sep
FROM runs AS r
JOIN plant_samples AS p ON p.scenario_hash = r.scenario_hash
WHERE (:nominal_hash IS NULL OR p.nominal_hash = :nominal_hash)
ORDER BY p.nominal_hash, r.r_o, r.k1, r.k2, p.seed, p.sample;
