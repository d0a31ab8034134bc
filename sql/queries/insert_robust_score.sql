-- insert_robust_score: one gain pair's robust score (the columns of robust_scores, in order).
INSERT INTO robust_scores (
    scenario_hash, r_o, k1, k2, nominal_run_id, samples, safe_fraction, good_fraction,
    worst_clearance, cvar_clearance, mean_effort, mean_track_sep, robust_safe, robust_good,
    score, alpha, margin, cvar_level, effort, safety, scored_at
)
VALUES (
    :scenario_hash, :r_o, :k1, :k2, :nominal_run_id, :samples, :safe_fraction, :good_fraction,
    :worst_clearance, :cvar_clearance, :mean_effort, :mean_track_sep, :robust_safe, :robust_good,
    :score, :alpha, :margin, :cvar_level, :effort, :safety, :scored_at
)
