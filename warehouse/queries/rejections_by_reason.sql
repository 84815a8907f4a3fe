-- Rejected recordings by reason: how many files, the latest rejection, and one example file
-- and message for each reason.
SELECT
    reason,
    count(*) AS n_files,
    max(rejected_at) AS last_rejected_at,
    min(source_uri) AS example_uri,
    arg_min(message, source_uri) AS example_message
FROM rejected_recordings
GROUP BY reason
ORDER BY n_files DESC, reason
