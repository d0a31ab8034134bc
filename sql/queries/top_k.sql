-- top_k: the training table (the paper's Table 1): per (scenario, r_o), the :k best good runs
-- by score, rank 1 first. Same ranking and tie-breaking as ranked_runs.sql: score descending,
-- then κ1 ascending, then κ2 ascending, then run_id.
-- :scenario_hash restricts to one scenario (NULL: every scenario in the database).
SELECT scenario_hash, r_o, k1, k2, score, rank
FROM (
    SELECT
        r.scenario_hash,
        r.r_o,
        r.k1,
        r.k2,
        s.score,
        ROW_NUMBER() OVER (
            PARTITION BY r.scenario_hash, r.r_o
            ORDER BY s.score DESC, r.k1 ASC, r.k2 ASC, r.run_id ASC
        ) AS rank
    FROM runs AS r
    JOIN scores AS s ON s.run_id = r.run_id
    WHERE r.status = 'good' AND s.score > 0
      AND (:scenario_hash IS NULL OR r.scenario_hash = :scenario_hash)
)
WHERE rank <= :k
ORDER BY scenario_hash, r_o, rank;
