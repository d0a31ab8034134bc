-- gain_range: the smallest and largest ECBF gain of the swept grid (both κ1 and κ2).
SELECT MIN(MIN(k1), MIN(k2)) AS k_min, MAX(MAX(k1), MAX(k2)) AS k_max, COUNT(*) AS runs
FROM runs;
