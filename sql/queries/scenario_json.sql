-- scenario_json: the stored scenario of a hash (?).
SELECT scenario_json FROM scenarios WHERE scenario_hash = ?
