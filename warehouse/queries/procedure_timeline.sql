-- The timeline of one procedure ($procedure_id) under its task's current model: one row per
-- segment in order, times in seconds from the procedure's start, with the transitions that
-- the model pruned or compacted inside the segment.
SELECT
    s.segment_index,
    (s.start_ns - p.start_ns) / 1e9 AS start_s,
    (s.end_ns - p.start_ns) / 1e9 AS end_s,
    s.duration_s,
    s.start_frame,
    s.end_frame,
    s.start_cluster_id,
    s.end_cluster_id,
    count(t.t_ns) FILTER (WHERE t.status = 'pruned') AS n_pruned_inside,
    count(t.t_ns) FILTER (WHERE t.status = 'compacted') AS n_compacted_inside,
    s.model_id
FROM current_segments s
JOIN procedures p ON p.procedure_id = s.procedure_id
LEFT JOIN transitions t
    ON t.model_id = s.model_id AND t.procedure_id = s.procedure_id
    AND t.status <> 'kept' AND t.t_ns >= s.start_ns AND t.t_ns < s.end_ns
WHERE s.procedure_id = $procedure_id
GROUP BY ALL
ORDER BY s.segment_index
