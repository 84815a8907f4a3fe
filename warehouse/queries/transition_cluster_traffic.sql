-- Transition clusters of every current model and how many procedures pass through each:
-- a procedure passes through a cluster when one of its kept transitions belongs to it.
-- share_of_procedures is relative to the procedures the model segmented.
WITH cur AS (
    SELECT model_id, task FROM models WHERE is_current
),
segmented AS (
    SELECT t.model_id, count(DISTINCT t.procedure_id) AS n
    FROM transitions t JOIN cur USING (model_id)
    GROUP BY t.model_id
),
through AS (
    SELECT t.model_id, t.cluster_id,
           count(*) AS n_kept_transitions,
           count(DISTINCT t.procedure_id) AS n_procedures_through
    FROM transitions t JOIN cur USING (model_id)
    WHERE t.status = 'kept'
    GROUP BY t.model_id, t.cluster_id
)
SELECT
    c.task,
    c.model_id,
    c.cluster_id,
    c.pruned,
    c.time_lo_s,
    c.time_hi_s,
    coalesce(th.n_kept_transitions, 0) AS n_kept_transitions,
    coalesce(th.n_procedures_through, 0) AS n_procedures_through,
    coalesce(th.n_procedures_through, 0) / nullif(sg.n, 0) AS share_of_procedures
FROM transition_clusters c
JOIN cur USING (model_id)
LEFT JOIN through th ON th.model_id = c.model_id AND th.cluster_id = c.cluster_id
LEFT JOIN segmented sg ON sg.model_id = c.model_id
ORDER BY c.task, c.cluster_id
