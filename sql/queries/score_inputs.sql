-- score_inputs: what `cbfsweep score` needs of every run (docs/scoring.md).
-- A run is good only when its status is 'good'; failed runs have no metrics and score 0.
SELECT
    run_id,
    scenario_hash,
    r_o,
    k1,
    k2,
    status,
    CASE WHEN status = 'good' AND COALESCE(good_run, 0) THEN 1 ELSE 0 END AS good_run,
    ctrl_effort,
    ctrl_effort_dyn,
    track_sep
FROM runs
ORDER BY scenario_hash, r_o, k1, k2, run_id;
