-- insert_scenario: store a scenario (hash, JSON) unless it is stored.
INSERT OR IGNORE INTO scenarios (scenario_hash, scenario_json) VALUES (?, ?)
