-- Which annotated gesture switches the current model of each task finds, by the two gestures
-- they join, from its latest evaluation (`tsc-pipeline evaluate`): how many there were, how
-- many were found within the tolerance, the recall, and the same pair's recall in the latest
-- evaluation of the task's previous evaluated model (NULL when none), most frequent pair first.
WITH latest AS (
    SELECT model_id, max(evaluated_at) AS evaluated_at
    FROM evaluations
    GROUP BY model_id
),
pairs AS (
    SELECT m.task, m.model_id, m.trained_at, m.is_current, s.before_gesture,
           s.after_gesture, s.n_switches, s.n_found, s.boundary_tolerance_s,
           s.n_found / nullif(s.n_switches, 0) AS recall
    FROM evaluation_switches s
    JOIN latest l ON l.model_id = s.model_id AND l.evaluated_at = s.evaluated_at
    JOIN models m ON m.model_id = s.model_id
),
with_previous AS (
    SELECT *, lag(recall) OVER (
        PARTITION BY task, before_gesture, after_gesture ORDER BY trained_at, model_id
    ) AS previous_recall
    FROM pairs
)
SELECT task, model_id, before_gesture, after_gesture, n_switches, n_found, recall,
       previous_recall, boundary_tolerance_s
FROM with_previous
WHERE is_current
ORDER BY task, n_switches DESC, before_gesture, after_gesture
