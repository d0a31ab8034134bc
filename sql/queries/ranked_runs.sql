-- ranked_runs: every run with the two rules it is judged by, its stored score and its rank.
-- The SQL twin of cbfsweep/score.py (good_mask, grid_run_ids, RANK_ORDER / rank_runs);
-- tests/test_ranking.py holds the twins equal on a real database. Every query of a training
-- table, a ranking, the score inputs or the gain range is this one (docs/scoring.md).
--   good_run  status 'good' and good_run true (a failed run's NULL is false)
--   grid_run  linked (sweep_runs) to a sweep whose grid_name starts with none of
--             :search_prefix, :held_out_prefix, :sample_prefix (score.SEARCH_SWEEP_PREFIX,
--             HELD_OUT_..., SAMPLE_...)
--   rank      among the good grid-eligible runs with a score > 0 of each (scenario, r_o):
--             score descending, then κ1, κ2, run_id ascending; 1 = best, NULL = not ranked
-- :scenario_hash  one scenario (NULL: every scenario)
-- :grid_only      1: grid runs only (training table, ranking, gain range); 0: every run
-- :ranked_only    1: ranked runs only; 0: every run
-- :rank_max       ranks up to this one (NULL: all); it leaves out the runs with no rank
WITH judged AS (
    SELECT
        r.run_id,
        r.scenario_hash,
        r.r_o,
        r.k1,
        r.k2,
        r.status,
        (r.status = 'good' AND COALESCE(r.good_run, 0)) AS good_run,
        EXISTS (
            SELECT 1
            FROM sweep_runs AS l
            JOIN sweeps AS w ON w.id = l.sweep_id
            WHERE l.run_id = r.run_id
              AND substr(w.grid_name, 1, length(:search_prefix)) <> :search_prefix
              AND substr(w.grid_name, 1, length(:held_out_prefix)) <> :held_out_prefix
              AND substr(w.grid_name, 1, length(:sample_prefix)) <> :sample_prefix
        ) AS grid_run,
        r.min_clearance,
        r.min_clearance_arm,
        r.ctrl_effort,
        r.ctrl_effort_dyn,
        r.track_sep,
        r.collided_arm,
        r.min_clearance_mesh,
        s.score,
        s.effort,
        s.normalise,
        s.safety,
        s.margin
    FROM runs AS r
    LEFT JOIN scores AS s ON s.run_id = r.run_id
    WHERE (:scenario_hash IS NULL OR r.scenario_hash = :scenario_hash)
),
eligible AS (
    SELECT *, (good_run AND COALESCE(score, 0) > 0) AS rankable
    FROM judged
    WHERE grid_run OR NOT :grid_only
),
ranked AS (
    SELECT
        *,
        CASE WHEN rankable THEN ROW_NUMBER() OVER (
            PARTITION BY scenario_hash, r_o, rankable
            ORDER BY score DESC, k1 ASC, k2 ASC, run_id ASC
        ) END AS rank
    FROM eligible
)
SELECT
    scenario_hash,
    r_o,
    k1,
    k2,
    score,
    rank,
    run_id,
    status,
    good_run,
    grid_run,
    ctrl_effort,
    ctrl_effort_dyn,
    track_sep,
    collided_arm,
    min_clearance_mesh,
    min_clearance,
    min_clearance_arm,
    effort,
    normalise,
    safety,
    margin
FROM ranked
WHERE (NOT :ranked_only OR rank IS NOT NULL)
  AND (:rank_max IS NULL OR rank <= :rank_max)
ORDER BY scenario_hash, r_o, rank IS NULL, rank, k1, k2, run_id;
