-- How each kept cluster of the current model of each task agrees with the annotation, from
-- its latest evaluation (`tsc-pipeline evaluate`): of the scored procedures with a kept
-- transition of the cluster, in how many its transitions there come within the tolerance of
-- no, one, or several compacted gesture switches, and the share holding one (a procedure's
-- TSC-Surgeme is the share of its clusters holding one). A cluster that holds none in most of
-- its procedures marks a motion change the annotators do not mark. In time order, with the
-- cluster's window and, for a slot of a repeatedly visited region, its region and visit.
WITH latest AS (
    SELECT model_id, max(evaluated_at) AS evaluated_at
    FROM evaluations
    GROUP BY model_id
)
SELECT
    m.task,
    m.model_id,
    a.cluster_id,
    c.time_lo_s,
    c.time_hi_s,
    c.slot_region,
    c.slot_rank,
    a.n_procedures,
    a.n_no_switch,
    a.n_one_switch,
    a.n_several_switches,
    a.n_one_switch / nullif(a.n_procedures, 0) AS share_one_switch,
    a.boundary_tolerance_s
FROM evaluation_clusters a
JOIN latest l ON l.model_id = a.model_id AND l.evaluated_at = a.evaluated_at
JOIN models m ON m.model_id = a.model_id
LEFT JOIN transition_clusters c ON c.model_id = a.model_id AND c.cluster_id = a.cluster_id
WHERE m.is_current
ORDER BY m.task, c.time_lo_s, a.cluster_id
