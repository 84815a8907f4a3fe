-- The repeated visits of one state region in every current model (the slots TSC cuts by the
-- visits' order, `transition_clusters.slot_region` / `slot_rank`), in visit order: how many
-- procedures make each visit (a kept transition in its slot), when (median seconds from the
-- procedure's start) and how long the segment it starts lasts (median and quartiles, s).
WITH cur AS (
    SELECT model_id FROM models WHERE is_current
),
starts AS (
    SELECT t.model_id, t.cluster_id,
           count(DISTINCT t.procedure_id) AS n_procedures,
           median(t.t_s) AS median_start_s
    FROM transitions t JOIN cur USING (model_id)
    WHERE t.status = 'kept'
    GROUP BY t.model_id, t.cluster_id
),
durations AS (
    SELECT s.model_id, s.start_cluster_id AS cluster_id,
           median(s.duration_s) AS median_duration_s,
           quantile_cont(s.duration_s, 0.25) AS duration_q25_s,
           quantile_cont(s.duration_s, 0.75) AS duration_q75_s
    FROM segments s JOIN cur USING (model_id)
    WHERE s.start_cluster_id IS NOT NULL
    GROUP BY s.model_id, s.start_cluster_id
)
SELECT
    c.task,
    c.model_id,
    c.slot_region,
    c.slot_rank,
    c.cluster_id,
    c.pruned,
    coalesce(st.n_procedures, 0) AS n_procedures,
    st.median_start_s,
    d.median_duration_s,
    d.duration_q25_s,
    d.duration_q75_s
FROM transition_clusters c
JOIN cur USING (model_id)
LEFT JOIN starts st ON st.model_id = c.model_id AND st.cluster_id = c.cluster_id
LEFT JOIN durations d ON d.model_id = c.model_id AND d.cluster_id = c.cluster_id
WHERE c.slot_region IS NOT NULL
ORDER BY c.task, c.slot_region, c.slot_rank
