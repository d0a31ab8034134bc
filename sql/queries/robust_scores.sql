-- robust_scores: every gain pair's robust score (one nominal scenario, :scenario_hash; NULL:
-- every one), with its rank among the robust-good pairs of its (scenario, r_o): score
-- descending, then κ1, κ2 ascending (RANK_ORDER of cbfsweep/results/score.py); NULL: not ranked.
SELECT
    *,
    CASE WHEN robust_good AND score > 0 THEN ROW_NUMBER() OVER (
        PARTITION BY scenario_hash, r_o, (robust_good AND score > 0)
        ORDER BY score DESC, k1 ASC, k2 ASC
    ) END AS rank
FROM robust_scores
WHERE (:scenario_hash IS NULL OR scenario_hash = :scenario_hash)
ORDER BY scenario_hash, r_o, rank IS NULL, rank, k1, k2;
