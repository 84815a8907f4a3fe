-- Every model of every task, newest first within the task, with its latest evaluation
-- (boundary F1, NMI, TSC-Surgeme, Surgeme-TSC; NULL when never evaluated) and how many
-- procedures it segmented.
WITH latest_eval AS (
    SELECT model_id, boundary_f1, nmi, tsc_surgeme, surgeme_tsc, evaluated_at,
           row_number() OVER (PARTITION BY model_id ORDER BY evaluated_at DESC) AS k
    FROM evaluations
),
segmented AS (
    SELECT model_id, count(DISTINCT procedure_id) AS n_segmented
    FROM segments
    GROUP BY model_id
)
SELECT
    m.task,
    m.model_id,
    m.trained_at,
    m.is_current,
    m.n_procedures,
    coalesce(sg.n_segmented, 0) AS n_segmented,
    m.n_regimes,
    m.n_transition_clusters,
    e.boundary_f1,
    e.nmi,
    e.tsc_surgeme,
    e.surgeme_tsc,
    e.evaluated_at
FROM models m
LEFT JOIN segmented sg USING (model_id)
LEFT JOIN latest_eval e ON e.model_id = m.model_id AND e.k = 1
ORDER BY m.task, m.trained_at DESC, m.model_id
