-- ranked_runs: the good, scored runs of every (scenario, r_o) group, best first.
-- rank 1 is the best run. Ties in score are broken by the smaller κ1, then the smaller κ2
-- (the gentler filter), then run_id, so the order never depends on insertion order.
-- :rank_max limits the ranks returned (NULL: all).
SELECT
    scenario_hash,
    r_o,
    k1,
    k2,
    score,
    rank,
    run_id,
    ctrl_effort,
    ctrl_effort_dyn,
    track_sep,
    effort,
    normalise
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
        ) AS rank,
        r.run_id,
        r.ctrl_effort,
        r.ctrl_effort_dyn,
        r.track_sep,
        s.effort,
        s.normalise
    FROM runs AS r
    JOIN scores AS s ON s.run_id = r.run_id
    WHERE r.status = 'good' AND s.score > 0
)
WHERE :rank_max IS NULL OR rank <= :rank_max
ORDER BY scenario_hash, r_o, rank;
