-- delete_robust_scores: empty the robust_scores table (before writing every pair's again).
DELETE FROM robust_scores
