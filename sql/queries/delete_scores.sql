-- delete_scores: empty the scores table (before writing every run's score again).
DELETE FROM scores
