-- Mean segment duration per task and skill level, under each task's current model.
-- One row per (task, skill); skill NULL when the recording did not say.
SELECT
    s.task,
    p.skill,
    count(DISTINCT s.procedure_id) AS n_procedures,
    count(*) AS n_segments,
    avg(s.duration_s) AS mean_duration_s,
    stddev_samp(s.duration_s) AS sd_duration_s,
    count(*) / count(DISTINCT s.procedure_id) AS segments_per_procedure
FROM current_segments s
JOIN procedures p ON p.procedure_id = s.procedure_id
GROUP BY s.task, p.skill
ORDER BY s.task, p.skill NULLS LAST
