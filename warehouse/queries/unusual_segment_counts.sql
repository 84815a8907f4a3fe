-- Procedures whose number of segments (under the task's current model) is unusual within
-- their task: |z| > 2 (z from the task's mean and sample standard deviation), or outside
-- the Tukey fences [q1 - 1.5 IQR, q3 + 1.5 IQR]. One row per flagged procedure.
WITH counts AS (
    SELECT task, procedure_id, count(*) AS n_segments
    FROM current_segments
    GROUP BY task, procedure_id
),
stats AS (
    SELECT
        task,
        avg(n_segments) AS mean_n,
        stddev_samp(n_segments) AS sd_n,
        quantile_cont(n_segments, 0.25) AS q1,
        quantile_cont(n_segments, 0.75) AS q3
    FROM counts
    GROUP BY task
),
scored AS (
    SELECT
        c.task,
        c.procedure_id,
        c.n_segments,
        st.mean_n AS task_mean,
        CASE WHEN st.sd_n > 0 THEN (c.n_segments - st.mean_n) / st.sd_n END AS z,
        st.q1 - 1.5 * (st.q3 - st.q1) AS low_fence,
        st.q3 + 1.5 * (st.q3 - st.q1) AS high_fence
    FROM counts c
    JOIN stats st USING (task)
)
SELECT
    task,
    procedure_id,
    n_segments,
    task_mean,
    z,
    low_fence,
    high_fence,
    coalesce(abs(z) > 2, false) AS z_outlier,
    (n_segments < low_fence OR n_segments > high_fence) AS iqr_outlier
FROM scored
WHERE coalesce(abs(z) > 2, false) OR n_segments < low_fence OR n_segments > high_fence
ORDER BY task, procedure_id
