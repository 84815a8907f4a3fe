"""`tsc-pipeline query` cannot write any file or database (issue 10): writing statements are
refused with a message naming them, the read-only connection cannot reach files outside the
lake nor unlock its configuration, and the lake views still read the lake."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

import warehouse as wh
from flows import cli
from flows.artifacts import model_path, save_model_atomic
from ingest import features as F
from ingest import lake
from ingest.align import align_recording
from ingest.types import RecordingData, TopicArrays
from schemas.topics import MEASURED_CP
from warehouse.testing import populate


def _kinematics(n: int = 20):
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    vals = {s: np.zeros(n) for s in ("x", "y", "z", "qx", "qy", "qz")}
    vals["qw"], vals["x"] = np.ones(n), np.arange(n, dtype=float) / 100
    topic = MEASURED_CP.topic("PSM1")
    recording = RecordingData("mem://x", "a" * 64, {}, {topic: TopicArrays(topic, t, vals)})
    return align_recording(recording, rate_hz=100.0).table


@pytest.fixture
def data(tmp_path) -> Path:
    root = tmp_path / "data"
    with wh.writer(root) as con:
        populate(con)
    kin = _kinematics()
    lake.write_kinematics(root, "suturing", "sut_01", kin, source_sha256="b" * 64)
    x = np.arange(len(kin) * 2, dtype=float).reshape(-1, 2)
    F.write_features(root, "suturing", "sut_01", x, ["psm1_x", "psm1_y"],
                     kin.column("t_ns").to_numpy(), kin.column("t_s").to_numpy())
    save_model_atomic(model_path(root, "suturing", "sut_m2"), {"model": [1.0]}, within=root)
    return root


def snapshot(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` (the warehouse file too), by relative path."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _query(data: Path, sql: str, capsys) -> tuple[int, str, str]:
    code = cli.main(["query", sql, "--data", str(data)])
    out, err = capsys.readouterr()
    return code, out, err


WRITES = {
    "COPY": "COPY (SELECT 1 AS x) TO '{kin}' (FORMAT parquet)",
    "COPY (model)": "COPY (SELECT 1 AS x) TO '{model}' (FORMAT csv)",
    "ATTACH": "ATTACH '{other}' AS o (READ_WRITE); CREATE TABLE o.t (a INT); "
              "INSERT INTO o.t VALUES (1)",
    "ATTACH (in the lake)": "ATTACH '{lake}/x.db' AS o (READ_WRITE)",
    "SET": "SET enable_external_access = true",
    "EXPORT": "EXPORT DATABASE '{lake}/export'",
    "INSTALL": "INSTALL httpfs",
    "LOAD": "LOAD httpfs",
    "EXPLAIN ANALYZE": "EXPLAIN ANALYZE COPY (SELECT 1) TO '{kin}'",
    "SELECT then COPY": "SELECT 1; COPY (SELECT 2) TO '{kin}'",
    "INSERT": "INSERT INTO procedures (procedure_id, task, status) VALUES ('x', 'y', 'ok')",
}


@pytest.mark.parametrize("name", list(WRITES))
def test_writing_statements_are_refused_and_change_no_file(data, tmp_path, capsys, name):
    kin = lake.kinematics_path(data, "suturing", "sut_01")
    sql = WRITES[name].format(kin=kin, model=model_path(data, "suturing", "sut_m2"),
                              other=tmp_path / "other.db", lake=data / "lake")
    before, outside = snapshot(data), sorted(os.listdir(tmp_path))
    code, out, err = _query(data, sql, capsys)
    assert code == cli.EXIT_RUN_FAILED and out == ""
    word = name.split(" (")[0].split(" then ")[-1]
    assert f"query refused: {word} statements are not allowed" in err
    assert "read-only" in err
    assert snapshot(data) == before and sorted(os.listdir(tmp_path)) == outside


def test_the_read_only_connection_itself_cannot_leave_the_lake_or_unlock(data, tmp_path):
    """Below the statement check: DuckDB's own settings (external access off, only the lake
    allowed, configuration locked) on every read-only connection."""
    import duckdb

    outside = tmp_path / "stolen.csv"
    with wh.reader(data) as con:
        for sql in (f"COPY (SELECT 1) TO '{outside}'",
                    f"COPY (SELECT 1) TO '{model_path(data, 'suturing', 'sut_m2')}'",
                    f"ATTACH '{tmp_path / 'other.db'}' AS o (READ_WRITE)",
                    "SELECT * FROM read_csv('/etc/passwd')",
                    f"SELECT * FROM read_blob('{model_path(data, 'suturing', 'sut_m2')}')"):
            with pytest.raises(duckdb.PermissionException, match="disabled by configuration"):
                con.execute(sql)
        for setting in ("enable_external_access = true", "allowed_directories = ['/']",
                        "lock_configuration = false"):
            with pytest.raises(duckdb.InvalidInputException, match="locked"):
                con.execute(f"SET {setting}")
        # a second read-only connection in the same process shares the locked instance
        with wh.reader(data) as again:
            assert again.execute("SELECT count(*) FROM kinematics").fetchall() == [(20,)]
    assert not outside.exists() and not (tmp_path / "other.db").exists()


def test_queries_still_read_the_tables_and_the_lake_views(data, capsys):
    code, out, err = _query(data, "SELECT task, procedure_id, count(*) AS n, max(psm1_x) AS x "
                            "FROM kinematics GROUP BY ALL", capsys)
    assert code == cli.EXIT_OK, err
    assert "suturing  sut_01" in out and " 20 " in out
    code, out, err = _query(data, "WITH f AS (SELECT * FROM features) SELECT count(*) AS n, "
                            "sum(psm1_y) AS s FROM f", capsys)
    assert code == cli.EXIT_OK and "20" in out, err
    for sql in ("DESCRIBE procedures", "SHOW TABLES", "SUMMARIZE segments",
                "EXPLAIN SELECT * FROM kinematics", "FROM procedures LIMIT 1"):
        code, out, err = _query(data, sql, capsys)
        assert code == cli.EXIT_OK, (sql, err)
    assert _query(data, "", capsys)[0] == cli.EXIT_RUN_FAILED
