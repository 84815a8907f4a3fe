-- Segments per task under the current models: how many procedures they segment, how many
-- segments, and the mean segment duration in seconds.
SELECT
    task,
    count(DISTINCT procedure_id) AS procedures,
    count(*) AS segments,
    round(avg(duration_s), 2) AS mean_duration_s
FROM current_segments
GROUP BY task
ORDER BY task
