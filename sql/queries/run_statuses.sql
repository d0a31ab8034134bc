-- run_statuses: status of the stored runs among a JSON list of run ids (?).
SELECT run_id, status FROM runs WHERE run_id IN (SELECT value FROM json_each(?))
