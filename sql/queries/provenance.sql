-- provenance: every sweep, oldest first, with what the report's provenance table shows
-- (versions, git revision, machine, start and end) and n_simulated, the runs it simulated
-- (runs.sweep_id; the runs it reused from earlier sweeps are not counted). One scan of runs.
SELECT s.id, s.grid_name, s.solver, s.backend, s.jobs, s.n_runs, s.packages_json,
       s.git_revision, s.machine, s.started_at, s.finished_at,
       coalesce(r.n_simulated, 0) AS n_simulated
FROM sweeps AS s
LEFT JOIN (SELECT sweep_id, count(*) AS n_simulated FROM runs GROUP BY sweep_id) AS r
       ON r.sweep_id = s.id
ORDER BY s.id;
