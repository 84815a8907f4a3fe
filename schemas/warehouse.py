"""Columns of every warehouse table (CONTRACT.md section 2), as data.

``CONTRACT_TABLES`` are fixed by the contract: never rename or remove a column; the product
may append columns of its own after the contract's (``models.empty_reason``...). Tables the
product adds for itself are in ``EXTENSION_TABLES``. ``warehouse/`` turns these into DDL; no
other module writes a column list by hand.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Table:
    name: str
    columns: tuple[tuple[str, str], ...]  # (name, DuckDB type)
    primary_key: tuple[str, ...] = ()

    @property
    def column_names(self) -> list[str]:
        return [c for c, _ in self.columns]


PROCEDURES = Table(
    "procedures",
    (
        ("procedure_id", "VARCHAR"),
        ("task", "VARCHAR"),
        ("operator", "VARCHAR"),
        ("skill", "VARCHAR"),
        ("source_uri", "VARCHAR"),
        ("source_sha256", "VARCHAR"),
        ("start_ns", "BIGINT"),
        ("end_ns", "BIGINT"),
        ("n_frames", "INTEGER"),
        ("status", "VARCHAR"),
        ("ingested_at", "TIMESTAMP"),
    ),
    primary_key=("procedure_id",),
)
REJECTED_RECORDINGS = Table(
    "rejected_recordings",
    (
        ("source_uri", "VARCHAR"),
        ("source_sha256", "VARCHAR"),
        ("reason", "VARCHAR"),
        ("message", "VARCHAR"),
        ("rejected_at", "TIMESTAMP"),
    ),
)
MODELS = Table(
    "models",
    (
        ("model_id", "VARCHAR"),
        ("task", "VARCHAR"),
        ("trained_at", "TIMESTAMP"),
        ("is_current", "BOOLEAN"),
        ("params", "JSON"),
        ("n_procedures", "INTEGER"),
        ("n_regimes", "INTEGER"),
        ("n_transition_clusters", "INTEGER"),
        # Extensions after the contract's columns: why a model kept no cluster (NULL when it
        # kept one), how many of its procedures got no kept transition (one segment), and the
        # procedure whose timeline its repeated visits are timed on (repeat_clock="aligned";
        # NULL on the duration's clock).
        ("empty_reason", "VARCHAR"),
        ("n_procedures_without_transitions", "INTEGER"),
        ("clock_reference_procedure", "VARCHAR"),
    ),
    primary_key=("model_id",),
)
TRANSITION_CLUSTERS = Table(
    "transition_clusters",
    (
        ("model_id", "VARCHAR"),
        ("cluster_id", "INTEGER"),
        ("task", "VARCHAR"),
        ("state_mean", "DOUBLE[]"),
        ("state_cov", "DOUBLE[]"),
        ("time_lo_s", "DOUBLE"),
        ("time_hi_s", "DOUBLE"),
        ("n_transitions", "INTEGER"),
        ("n_procedures", "INTEGER"),
        ("pruned", "BOOLEAN"),
        # Extension after the contract's columns: which rule pruned the cluster (NULL when
        # kept), PRUNED_BY_RHO or PRUNED_BY_TRANSIENT_MERGE.
        ("pruned_by", "VARCHAR"),
        # Extensions: a slot of a repeatedly visited region (tsc.slots; NULL otherwise): its
        # region, named by the cluster_id of the region's first slot, and its visit order
        # there (1 = each procedure's first visit).
        ("slot_region", "INTEGER"),
        ("slot_rank", "INTEGER"),
    ),
)
#: ``transition_clusters.pruned_by``: fitted on transitions of fewer than rho of the
#: procedures (step 8), or left with kept transitions in fewer than rho of them by one
#: boundary per transient (``tsc.transients``; ``n_procedures`` is then still the fitted one).
PRUNED_BY_RHO = "rho"
PRUNED_BY_TRANSIENT_MERGE = "transient_merge"
TRANSITIONS = Table(
    "transitions",
    (
        ("model_id", "VARCHAR"),
        ("procedure_id", "VARCHAR"),
        ("t_ns", "BIGINT"),
        ("t_s", "DOUBLE"),
        ("frame", "INTEGER"),
        ("regime_from", "INTEGER"),
        ("regime_to", "INTEGER"),
        ("cluster_id", "INTEGER"),
        ("status", "VARCHAR"),
    ),
)
SEGMENTS = Table(
    "segments",
    (
        ("model_id", "VARCHAR"),
        ("procedure_id", "VARCHAR"),
        ("task", "VARCHAR"),
        ("segment_index", "INTEGER"),
        ("start_ns", "BIGINT"),
        ("end_ns", "BIGINT"),
        ("start_frame", "INTEGER"),
        ("end_frame", "INTEGER"),
        ("duration_s", "DOUBLE"),
        ("start_cluster_id", "INTEGER"),
        ("end_cluster_id", "INTEGER"),
    ),
)
CURRENT_SEGMENTS_VIEW = "current_segments"

CONTRACT_TABLES: tuple[Table, ...] = (
    PROCEDURES, REJECTED_RECORDINGS, MODELS, TRANSITION_CLUSTERS, TRANSITIONS, SEGMENTS,
)

PROCEDURE_STATUSES: tuple[str, ...] = ("ok", "salvaged")
#: ``transitions.status``: the words of ``tsc.types.STATUSES`` (a test checks they agree).
TRANSITION_KEPT = "kept"
TRANSITION_PRUNED = "pruned"
TRANSITION_COMPACTED = "compacted"
TRANSITION_STATUSES: tuple[str, ...] = (TRANSITION_KEPT, TRANSITION_PRUNED, TRANSITION_COMPACTED)
REJECTION_REASONS: tuple[str, ...] = (
    "empty", "not_mcap", "no_pose_topics", "missing_task", "corrupt", "too_large",
    "conflict", "no_messages", "unreadable",
    # added with issue 10 (hostile input): a pose channel whose ROS 2 message definition
    # mcap_ros2 cannot parse; values outside physical limits; timestamps no clock can hold
    "bad_schema", "implausible_values", "implausible_timestamps",
)

#: Rejections a run's ``--task`` can undo: such files are read again when one is given.
REJECTIONS_A_TASK_FIXES: tuple[str, ...] = ("missing_task",)

# --- tables the product adds (extensions, not in the contract) ---------------------------
SCHEMA_VERSION = Table("schema_version", (("version", "INTEGER"), ("applied_at", "TIMESTAMP")))
PROCEDURE_DETAILS = Table(
    "procedure_details",
    (
        ("procedure_id", "VARCHAR"),
        ("site", "VARCHAR"),
        ("robot", "VARCHAR"),
        ("started_at", "VARCHAR"),
        ("duration_s", "DOUBLE"),
        ("n_messages", "BIGINT"),
        ("n_dropped_nonfinite", "BIGINT"),
        ("n_duplicate_timestamps", "BIGINT"),
        ("n_out_of_order", "BIGINT"),
        ("salvage_note", "VARCHAR"),
        ("topics", "VARCHAR[]"),
        ("has_annotations", "BOOLEAN"),
        # Added with issue 10 (ensure_schema adds them to older warehouses; NULL in older
        # rows): samples dropped as physically implausible (ingest.plausibility), and
        # messages dropped for lying more than an hour from the median message time.
        ("n_dropped_implausible", "BIGINT"),
        ("n_dropped_time_outliers", "BIGINT"),
    ),
    primary_key=("procedure_id",),
)
EVALUATIONS = Table(
    "evaluations",
    (
        ("model_id", "VARCHAR"),
        ("task", "VARCHAR"),
        ("evaluated_at", "TIMESTAMP"),
        ("n_procedures", "INTEGER"),
        ("tsc_surgeme", "DOUBLE"),
        ("surgeme_tsc", "DOUBLE"),
        ("boundary_precision", "DOUBLE"),
        ("boundary_recall", "DOUBLE"),
        ("boundary_f1", "DOUBLE"),
        ("boundary_tolerance_s", "DOUBLE"),
        ("nmi", "DOUBLE"),
        ("edit_score", "DOUBLE"),
        ("annotated_segments_mean", "DOUBLE"),
        ("annotated_segments_sd", "DOUBLE"),
        ("n_tsc_clusters", "INTEGER"),
        # Added later (ensure_schema adds them to older warehouses; NULL in older rows):
        # the paper's "segments + C/P" count, TSC's own segments per procedure, and
        # TSC-Surgeme / Surgeme-TSC on the clusters' global time windows.
        ("compacted_segments_mean", "DOUBLE"),
        ("compacted_segments_sd", "DOUBLE"),
        ("tsc_segments_mean", "DOUBLE"),
        ("window_tsc_surgeme", "DOUBLE"),
        ("window_surgeme_tsc", "DOUBLE"),
        # 95 % percentile-bootstrap intervals over the scored procedures (the model held
        # fixed; tsc.intervals): how much each figure depends on which procedures were scored.
        ("boundary_f1_ci_lo", "DOUBLE"),
        ("boundary_f1_ci_hi", "DOUBLE"),
        ("tsc_surgeme_ci_lo", "DOUBLE"),
        ("tsc_surgeme_ci_hi", "DOUBLE"),
        ("surgeme_tsc_ci_lo", "DOUBLE"),
        ("surgeme_tsc_ci_hi", "DOUBLE"),
        # The model's annotated procedures, of which n_procedures were scored: fewer when a
        # nightly run scored a sample (--evaluate-max) or a lake file was unreadable.
        ("n_annotated_procedures", "INTEGER"),
    ),
)

# Which annotated gesture switches an evaluation found, by the two gestures they join
# (reports.switch_recall): one row per pair, keyed to its ``evaluations`` row by
# (model_id, evaluated_at); n_found summed over the pairs is the recall's numerator.
EVALUATION_SWITCHES = Table(
    "evaluation_switches",
    (
        ("model_id", "VARCHAR"),
        ("evaluated_at", "TIMESTAMP"),
        ("boundary_tolerance_s", "DOUBLE"),
        ("before_gesture", "VARCHAR"),
        ("after_gesture", "VARCHAR"),
        ("n_switches", "INTEGER"),
        ("n_found", "INTEGER"),
    ),
)

# How each kept cluster of an evaluated model agrees with the annotation (TSC-Surgeme by
# cluster, reports.evaluate.cluster_agreement): of the scored procedures with a kept
# transition of the cluster, in how many its extent (those transitions ± the tolerance)
# holds no, one, or several compacted gesture switches. A procedure's TSC-Surgeme is the share
# of its clusters holding one; a cluster that holds none in most of its procedures marks a
# motion change the annotators do not mark. Keyed to its ``evaluations`` row by
# (model_id, evaluated_at).
EVALUATION_CLUSTERS = Table(
    "evaluation_clusters",
    (
        ("model_id", "VARCHAR"),
        ("evaluated_at", "TIMESTAMP"),
        ("boundary_tolerance_s", "DOUBLE"),
        ("cluster_id", "INTEGER"),
        ("n_procedures", "INTEGER"),
        ("n_no_switch", "INTEGER"),
        ("n_one_switch", "INTEGER"),
        ("n_several_switches", "INTEGER"),
    ),
)

# How reproducible each kept cluster of a model is (``tsc-pipeline stability``,
# tsc.stability): the model's procedures refitted with n_refits other random states
# (refit_random_states, comma-separated); a kept transition agrees where a refit keeps one
# within window_s of it in the same procedure, and a cluster's stability is the mean agreement
# of its kept transitions; its cohesion, the mean share of them a refit keeps in one of its
# clusters (at most the stability). No annotation is read. One assessment's rows share
# assessed_at.
CLUSTER_STABILITY = Table(
    "cluster_stability",
    (
        ("model_id", "VARCHAR"),
        ("assessed_at", "TIMESTAMP"),
        ("cluster_id", "INTEGER"),
        ("n_procedures", "INTEGER"),
        ("n_transitions", "INTEGER"),
        ("stability", "DOUBLE"),
        ("cohesion", "DOUBLE"),
        ("n_refits", "INTEGER"),
        ("refit_random_states", "VARCHAR"),
        ("window_s", "DOUBLE"),
    ),
)

# Which procedures each model was trained on ("trained"), later segmented with ("applied"), or
# left out of its fit because their features could not be used ("excluded", the reason is in
# procedure_details): a task needs retraining when it has procedures its current model was
# neither trained on nor excluded.
MODEL_PROCEDURES = Table(
    "model_procedures",
    (("model_id", "VARCHAR"), ("procedure_id", "VARCHAR"), ("role", "VARCHAR")),
    primary_key=("model_id", "procedure_id"),
)
MODEL_PROCEDURE_ROLES: tuple[str, ...] = ("trained", "applied", "excluded")

EXTENSION_TABLES: tuple[Table, ...] = (
    SCHEMA_VERSION, PROCEDURE_DETAILS, EVALUATIONS, MODEL_PROCEDURES, EVALUATION_SWITCHES,
    EVALUATION_CLUSTERS, CLUSTER_STABILITY,
)
ALL_TABLES: tuple[Table, ...] = CONTRACT_TABLES + EXTENSION_TABLES

#: How ``tsc-pipeline query --format`` prints a result (CONTRACT.md section 3), formatted by
#: ``warehouse.queries.format_table``; here so the command line can list them without
#: importing DuckDB.
QUERY_FORMATS: tuple[str, ...] = ("table", "csv", "json")
