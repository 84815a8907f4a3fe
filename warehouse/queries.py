"""Named queries (``warehouse/queries/*.sql``), arbitrary read-only SQL, and result formatting.

A named query's parameters are DuckDB named parameters (``$procedure_id``); the leading
``--`` comment of its file is its description.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import math
import re
from importlib import resources
from typing import Any

import duckdb
import pyarrow as pa

from schemas.warehouse import QUERY_FORMATS
from warehouse.schema import missing_tables

FORMATS = QUERY_FORMATS
_PARAM_RE = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")
_MAX_CELL = 60


class QueryError(ValueError):
    """A query that DuckDB refused (syntax, unknown table, write on a read-only warehouse…)."""


#: Statement kinds a query may contain: reading only (``SELECT`` covers ``WITH``, ``FROM …``,
#: ``VALUES``, ``DESCRIBE``, ``SHOW``, ``SUMMARIZE``, set operations); ``EXPLAIN`` without
#: ``ANALYZE`` (which would run the statement).
READ_STATEMENTS: frozenset[str] = frozenset({"SELECT", "EXPLAIN"})
READ_ONLY_HELP = ("`tsc-pipeline query` is read-only: SELECT / WITH / DESCRIBE / SHOW / "
                  "SUMMARIZE / EXPLAIN only; it cannot write files or databases (no COPY, "
                  "ATTACH, EXPORT, INSTALL, LOAD, SET, INSERT, ...)")
_LEADING_COMMENTS = re.compile(r"^(\s*(--[^\n]*(\n|$)|/\*.*?\*/))*\s*", re.S)


def _keywords(text: str, n: int) -> list[str]:
    return [w.upper() for w in _LEADING_COMMENTS.sub("", text).split(None, n)[:n]]


def check_read_only(con: duckdb.DuckDBPyConnection, sql: str) -> None:
    """Raise :class:`QueryError` unless every statement of ``sql`` only reads (parsed by
    DuckDB, before anything runs): the message names the refused statement."""
    try:
        statements = con.extract_statements(sql)
    except duckdb.Error as exc:
        raise QueryError(f"query failed: {exc}") from exc
    for st in statements:
        kind = st.type.name
        words = _keywords(st.query, 2)
        if kind not in READ_STATEMENTS or (kind == "EXPLAIN" and words[1:] == ["ANALYZE"]):
            what = " ".join(words[:2]) if kind == "EXPLAIN" else (words[:1] or [kind])[0]
            raise QueryError(f"query refused: {what} statements are not allowed. "
                             + READ_ONLY_HELP)


def _queries_dir() -> Any:
    return resources.files("warehouse") / "queries"


def list_queries() -> list[str]:
    """Names of the named queries, sorted."""
    return sorted(
        p.name[: -len(".sql")] for p in _queries_dir().iterdir() if p.name.endswith(".sql")
    )


def query_sql(name: str) -> str:
    """The SQL text of a named query; ValueError naming the known ones for an unknown name."""
    if name not in list_queries():
        raise ValueError(f"no query named {name!r}; known queries: {', '.join(list_queries())}")
    return (_queries_dir() / f"{name}.sql").read_text()


def query_description(name: str) -> str:
    """The leading comment of a named query, as one paragraph."""
    lines = []
    for line in query_sql(name).splitlines():
        if not line.startswith("--"):
            break
        lines.append(line[2:].strip())
    return " ".join(lines)


def _strip_comments_and_strings(sql: str) -> str:
    sql = re.sub(r"'(?:[^']|'')*'", "''", sql)
    return re.sub(r"--[^\n]*", "", sql)


def query_params(name: str) -> list[str]:
    """The ``$name`` parameters a named query needs, in order of first use."""
    found = _PARAM_RE.findall(_strip_comments_and_strings(query_sql(name)))
    return list(dict.fromkeys(found))


def _to_arrow(rel: duckdb.DuckDBPyRelation | None) -> pa.Table:
    if rel is None:  # a statement without a result (SET, PRAGMA…)
        return pa.table({})
    return rel.to_arrow_table()


def run_named_query(
    con: duckdb.DuckDBPyConnection, name: str, params: dict[str, Any] | None = None
) -> pa.Table:
    """Run ``warehouse/queries/<name>.sql`` with its named parameters; a pyarrow table."""
    params = dict(params or {})
    needed = query_params(name)
    missing = [p for p in needed if p not in params]
    if missing:
        raise ValueError(
            f"query {name!r} needs parameter(s) {', '.join('$' + p for p in missing)}"
        )
    extra = sorted(set(params) - set(needed))
    if extra:
        raise ValueError(f"query {name!r} takes no parameter(s) {extra}")
    check_read_only(con, query_sql(name))
    try:
        return _to_arrow(con.sql(query_sql(name), params=params or None))
    except duckdb.Error as exc:
        raise QueryError(f"query {name!r} failed: {exc}{_upgrade_hint(con, exc)}") from exc


def run_sql(con: duckdb.DuckDBPyConnection, sql: str) -> pa.Table:
    """Run arbitrary reading SQL (:func:`check_read_only`, also on a write connection); the
    last statement's result as arrow."""
    if not sql.strip():
        raise QueryError("empty SQL")
    check_read_only(con, sql)
    try:
        return _to_arrow(con.sql(sql))
    except duckdb.Error as exc:
        raise QueryError(f"query failed: {exc}{_upgrade_hint(con, exc)}") from exc


def _upgrade_hint(con: duckdb.DuckDBPyConnection, exc: duckdb.Error) -> str:
    """For an unknown table: the product's tables a warehouse of an older version lacks."""
    if not isinstance(exc, duckdb.CatalogException):
        return ""
    missing = [t for t in missing_tables(con) if t in str(exc)]  # the one the query named
    return (f" (this warehouse, made by an older tsc-pipeline, lacks {', '.join(missing)}: "
            "the next `tsc-pipeline run` on it adds them)") if missing else ""


# --- formatting ------------------------------------------------------------------------------


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dt.datetime | dt.date | dt.time):
        return v.isoformat()
    if isinstance(v, dt.timedelta):
        return v.total_seconds()
    if isinstance(v, bytes):
        return v.hex()
    if isinstance(v, list):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, int | float | str | bool) or v is None:
        return v
    return str(v)


def _cell(v: Any) -> str:
    if v is None:
        return "NULL"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list | dict):
        text = json.dumps(_jsonable(v))
    elif isinstance(v, dt.datetime):
        text = v.isoformat(sep=" ")
    else:
        text = str(v)
    return text if len(text) <= _MAX_CELL else text[: _MAX_CELL - 1] + "…"


def format_table(table: pa.Table, fmt: str = "table") -> str:
    """Render a result as ``table`` (aligned text), ``csv`` (with header) or ``json`` (an
    array of objects; NaN/inf as null, timestamps ISO 8601)."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; use one of {', '.join(FORMATS)}")
    names = table.column_names
    rows = table.to_pylist()
    if fmt == "json":
        return json.dumps([_jsonable(r) for r in rows], indent=1, ensure_ascii=False)
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(names)
        for r in rows:
            w.writerow(
                "" if r[c] is None else
                json.dumps(_jsonable(r[c])) if isinstance(r[c], list | dict) else
                _jsonable(r[c])
                for c in names
            )
        return buf.getvalue()
    cells = [[_cell(r[c]) for c in names] for r in rows]
    widths = [max([len(n)] + [len(row[i]) for row in cells]) for i, n in enumerate(names)]
    numeric = [
        pa.types.is_integer(f.type) or pa.types.is_floating(f.type) or pa.types.is_decimal(f.type)
        for f in table.schema
    ]

    def line(values: list[str]) -> str:
        return "  ".join(
            v.rjust(w) if num else v.ljust(w)
            for v, w, num in zip(values, widths, numeric, strict=True)
        ).rstrip()

    out = [line(names), "  ".join("-" * w for w in widths)] if names else []
    out += [line(row) for row in cells]
    out.append(f"({len(rows)} row{'s' if len(rows) != 1 else ''})")
    return "\n".join(out) + "\n"
