"""The DuckDB warehouse: schema and migrations, lake views, publishing models, named queries.

``warehouse/`` is the only place in the project where SQL is written; column lists come from
``schemas.warehouse``.
"""

from warehouse.db import (
    WAREHOUSE_FILE,
    DatabaseError,
    WarehouseBusy,
    WarehouseMissing,
    connect,
    require_warehouse,
    warehouse_path,
)
from warehouse.locks import RUN_LOCK_FILE, RunLocked, claim_run_lock, reader, run_lock, writer
from warehouse.outcomes import forget_exclusions, record_exclusions, rejected_sources
from warehouse.queries import (
    FORMATS,
    QueryError,
    format_table,
    list_queries,
    query_description,
    query_params,
    query_sql,
    run_named_query,
    run_sql,
)
from warehouse.reads import (
    current_model,
    known_sources,
    model_procedure_ids,
    procedures_for_task,
    tasks_with_new_procedures,
    tasks_with_other_params,
)
from warehouse.schema import CURRENT_VERSION, MIGRATIONS, ensure_schema, schema_version
from warehouse.store import (
    TEST_SLEEP_ENV,
    add_procedure_segmentation,
    make_model_current,
    publish_model,
    record_evaluation,
    record_procedure,
    record_rejection,
    record_stability,
)
from warehouse.views import refresh_lake_views

__all__ = [
    "CURRENT_VERSION",
    "FORMATS",
    "QueryError",
    "forget_exclusions",
    "format_table",
    "list_queries",
    "query_description",
    "query_params",
    "query_sql",
    "run_named_query",
    "run_sql",
    "MIGRATIONS",
    "RUN_LOCK_FILE",
    "TEST_SLEEP_ENV",
    "WAREHOUSE_FILE",
    "RunLocked",
    "DatabaseError",
    "WarehouseBusy",
    "WarehouseMissing",
    "add_procedure_segmentation",
    "claim_run_lock",
    "connect",
    "current_model",
    "make_model_current",
    "ensure_schema",
    "known_sources",
    "model_procedure_ids",
    "procedures_for_task",
    "publish_model",
    "reader",
    "record_evaluation",
    "record_stability",
    "record_exclusions",
    "record_procedure",
    "record_rejection",
    "refresh_lake_views",
    "rejected_sources",
    "require_warehouse",
    "run_lock",
    "schema_version",
    "tasks_with_new_procedures",
    "tasks_with_other_params",
    "warehouse_path",
    "writer",
]
