"""The small helpers every warehouse module uses to write SQL: a leaf (imports no other
warehouse module), so that ``db``, ``schema``, ``views``, ``store`` and ``reads`` can all use
it without importing each other.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import os
import sys
import time
from collections.abc import Iterator
from typing import Any

import duckdb


def quote(name: str) -> str:
    """A quoted SQL identifier."""
    return '"' + name.replace('"', '""') + '"'


def sql_literal(text: str) -> str:
    """``text`` as a quoted SQL string literal (for statements that take no parameters,
    such as ``SET`` and ``CREATE VIEW``)."""
    return "'" + text.replace("'", "''") + "'"


def fetch_dicts(
    con: duckdb.DuckDBPyConnection, sql: str, params: list[Any] | None = None
) -> list[dict[str, Any]]:
    """Run one query; every row as a dict keyed by the result's column names."""
    rows = con.execute(sql, params or []).fetchall()
    names = [d[0] for d in con.description or []]
    return [dict(zip(names, r, strict=True)) for r in rows]


def pause_for_tests(env_var: str, stage: str) -> None:
    """Sleep for ``$env_var`` seconds when that variable is set, saying so on stderr: how the
    fault tests stop a run at ``stage`` (mid-fit, mid-publish) to kill it there."""
    delay = os.environ.get(env_var)
    if delay:
        print(f"{env_var}: {stage}, sleeping {delay} s", file=sys.stderr, flush=True)
        time.sleep(float(delay))


def utcnow() -> dt.datetime:
    """Now, UTC, as the naive datetime DuckDB's ``TIMESTAMP`` columns hold."""
    return dt.datetime.now(dt.UTC).replace(tzinfo=None)


@contextlib.contextmanager
def transaction(con: duckdb.DuckDBPyConnection) -> Iterator[duckdb.DuckDBPyConnection]:
    """``BEGIN`` … ``COMMIT``; ``ROLLBACK`` on any error (then re-raise)."""
    con.execute("BEGIN TRANSACTION")
    try:
        yield con
    except BaseException:
        # After a failed statement DuckDB may already have aborted the transaction.
        with contextlib.suppress(duckdb.Error):
            con.execute("ROLLBACK")
        raise
    con.execute("COMMIT")
