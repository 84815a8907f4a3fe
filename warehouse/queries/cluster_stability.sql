-- How reproducible each kept cluster of the current model of each task is, from its latest
-- stability assessment (`tsc-pipeline stability`): the model's procedures refitted with other
-- random states, a cluster's stability is the mean, over its kept transitions, of the share of
-- refits keeping a transition within window_s of it in the same procedure (1: every refit
-- makes it again; near 0: this model's random state made it) and its cohesion the share a refit
-- keeps in one of its own clusters (1: the refits group these cuts as this model does). Beside
-- it, where the model was
-- evaluated, the share of its annotated procedures where the cluster holds one gesture switch
-- (`cluster_agreement`). Least stable first.
WITH assessed AS (
    SELECT model_id, max(assessed_at) AS assessed_at
    FROM cluster_stability
    GROUP BY model_id
),
evaluated AS (
    SELECT model_id, max(evaluated_at) AS evaluated_at
    FROM evaluations
    GROUP BY model_id
)
SELECT
    m.task,
    m.model_id,
    s.cluster_id,
    c.time_lo_s,
    c.time_hi_s,
    s.n_procedures,
    s.n_transitions,
    s.stability,
    s.cohesion,
    s.n_refits,
    s.refit_random_states,
    s.window_s,
    a.n_one_switch / nullif(a.n_procedures, 0) AS share_one_switch
FROM cluster_stability s
JOIN assessed l ON l.model_id = s.model_id AND l.assessed_at = s.assessed_at
JOIN models m ON m.model_id = s.model_id
LEFT JOIN transition_clusters c ON c.model_id = s.model_id AND c.cluster_id = s.cluster_id
LEFT JOIN evaluated e ON e.model_id = s.model_id
LEFT JOIN evaluation_clusters a
    ON a.model_id = s.model_id AND a.evaluated_at = e.evaluated_at AND a.cluster_id = s.cluster_id
WHERE m.is_current
ORDER BY m.task, s.stability, s.cluster_id
