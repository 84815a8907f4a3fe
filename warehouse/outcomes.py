"""What became of input that could not be used: procedures left out of a fit, files rejected.

* :func:`record_exclusions`: a procedure whose features cannot be used (``ingest.usability``)
  is noted in ``procedure_details`` and, under the model fitted without it, recorded in
  ``model_procedures`` with role ``excluded``, so its task is not retrained for it every night.
* :func:`rejected_sources`: the sha256s already in ``rejected_recordings``, which a run skips
  ("skipped (already rejected)") instead of reading and rejecting them again.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping

import duckdb

from warehouse.sql import transaction

EXCLUDED_NOTE = "excluded from training: "


def forget_exclusions(con: duckdb.DuckDBPyConnection, procedure_id: str) -> None:
    """The procedure is no longer recorded as excluded from its task's *current* model: the
    reason is gone (its lost lake file written again), so its task is retrained with it.
    Older models keep their record of what they left out."""
    con.execute("DELETE FROM model_procedures WHERE procedure_id = ? AND role = 'excluded' "
                "AND model_id IN (SELECT model_id FROM models WHERE is_current)",
                [procedure_id])


def record_exclusions(
    con: duckdb.DuckDBPyConnection, excluded: Mapping[str, str], model_id: str | None = None
) -> None:
    """Note in ``procedure_details`` why each procedure of ``excluded`` (id -> reason) was left
    out of its task's fit (once: the same note is not appended twice); with ``model_id``, also
    record them in ``model_procedures`` with role ``excluded``, so the task is not retrained
    for them again while that model is current. One transaction."""
    with transaction(con):
        for pid, why in excluded.items():
            args = {"note": EXCLUDED_NOTE + str(why), "pid": pid}
            con.execute(
                "UPDATE procedure_details SET salvage_note = CASE "
                "WHEN salvage_note IS NULL OR salvage_note = '' THEN $note "
                "WHEN contains(salvage_note, $note) THEN salvage_note "
                "ELSE salvage_note || '; ' || $note END WHERE procedure_id = $pid", args)
            con.execute(
                "INSERT INTO procedure_details (procedure_id, salvage_note) SELECT $pid, $note "
                "WHERE NOT EXISTS (SELECT 1 FROM procedure_details WHERE procedure_id = $pid)",
                args)
            if model_id is not None:
                con.execute(
                    "INSERT INTO model_procedures (model_id, procedure_id, role) "
                    "SELECT $m, $pid, 'excluded' WHERE NOT EXISTS (SELECT 1 FROM "
                    "model_procedures WHERE model_id = $m AND procedure_id = $pid)",
                    {"m": model_id, "pid": pid})


def rejected_sources(con: duckdb.DuckDBPyConnection,
                     retried_reasons: Collection[str] = ()) -> set[str]:
    """The sha256 of every file in ``rejected_recordings`` (rows without a digest left out),
    except those rejected only for one of ``retried_reasons`` (a ``missing_task`` file, when
    tonight's ``--task`` supplies one)."""
    rows = con.execute(
        "SELECT source_sha256, list(reason) FROM rejected_recordings "
        "WHERE source_sha256 IS NOT NULL GROUP BY source_sha256"
    ).fetchall()
    return {sha for sha, reasons in rows if not set(reasons) <= set(retried_reasons)}
