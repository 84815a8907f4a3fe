-- The current model of each task: how many procedures it was fitted on, its regimes and kept
-- transition clusters, how many procedures got no kept transition, and why a model that kept
-- nothing is empty (NULL otherwise).
SELECT
    task,
    model_id,
    n_procedures,
    n_regimes,
    n_transition_clusters,
    n_procedures_without_transitions,
    empty_reason
FROM models
WHERE is_current
ORDER BY task
