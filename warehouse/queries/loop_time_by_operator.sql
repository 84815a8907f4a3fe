-- Operators ranked by total time spent in loops, over the procedures of the current models.
-- Definition: in each procedure, order its transitions by time. A loop is a maximal run of
-- consecutive compacted transitions (loop compaction removed them because the demonstration
-- repeated a sub-task). The loop lasts from its first compacted transition to the next
-- transition that is not compacted (kept or pruned), or to the procedure's end_ns when none
-- follows. An operator's loop time is the sum over its procedures' loops.
WITH cur_t AS (
    SELECT t.procedure_id, t.t_ns, t.status
    FROM transitions t JOIN models m ON m.model_id = t.model_id
    WHERE m.is_current
),
ordered AS (
    SELECT procedure_id, t_ns, status,
           lag(status) OVER w AS prev_status
    FROM cur_t
    WINDOW w AS (PARTITION BY procedure_id ORDER BY t_ns, status)
),
loop_starts AS (
    SELECT procedure_id, t_ns AS start_ns
    FROM ordered
    WHERE status = 'compacted' AND (prev_status IS NULL OR prev_status <> 'compacted')
),
loops AS (
    SELECT
        ls.procedure_id,
        ls.start_ns,
        coalesce(
            (SELECT min(c.t_ns) FROM cur_t c
             WHERE c.procedure_id = ls.procedure_id AND c.t_ns > ls.start_ns
               AND c.status <> 'compacted'),
            p.end_ns
        ) AS end_ns
    FROM loop_starts ls JOIN procedures p ON p.procedure_id = ls.procedure_id
),
per_procedure AS (
    SELECT
        p.procedure_id,
        p.operator,
        (p.end_ns - p.start_ns) / 1e9 AS duration_s,
        count(l.start_ns) AS n_loops,
        coalesce(sum(l.end_ns - l.start_ns), 0) / 1e9 AS loop_time_s
    FROM procedures p
    JOIN (SELECT DISTINCT procedure_id FROM current_segments) seg USING (procedure_id)
    LEFT JOIN loops l USING (procedure_id)
    GROUP BY ALL
)
SELECT
    rank() OVER (ORDER BY sum(loop_time_s) DESC) AS rank,
    operator,
    count(*) AS n_procedures,
    sum(n_loops) AS n_loops,
    sum(loop_time_s) AS loop_time_s,
    sum(loop_time_s) / nullif(sum(duration_s), 0) AS loop_share
FROM per_procedure
GROUP BY operator
ORDER BY rank, operator NULLS LAST
