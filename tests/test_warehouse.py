"""Warehouse: contract layout, migrations, store functions, publish validation, lake views."""

from __future__ import annotations

import copy
import re
import shutil
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import warehouse as wh
from schemas import lake as L
from schemas import warehouse as W
from warehouse import store
from warehouse.testing import (
    NS,
    cluster_rows,
    populate,
    procedure_row,
    segmentation_rows,
)

CONTRACT_MD = Path(__file__).resolve().parents[1].parent / "shared" / "CONTRACT.md"


@pytest.fixture(scope="module")
def empty_root(tmp_path_factory):
    r = tmp_path_factory.mktemp("empty") / "data"
    with wh.writer(r):
        pass
    return r


@pytest.fixture
def con(empty_root, tmp_path):
    """A fresh warehouse with the current schema (a copy of one made once per module)."""
    shutil.copytree(empty_root, tmp_path / "data")
    with wh.writer(tmp_path / "data") as c:
        yield c


def _columns(con, name):
    return con.execute(
        "SELECT column_name, data_type FROM information_schema.columns "
        "WHERE table_schema = 'main' AND table_name = ? ORDER BY ordinal_position",
        [name],
    ).fetchall()


def _count(con, table, where="true", params=None):
    return con.execute(f"SELECT count(*) FROM {table} WHERE {where}", params or []).fetchall()[0][0]


def _contract_tables_from_markdown(text: str) -> dict[str, list[tuple[str, str]]]:
    section = text.split("## 2.", 1)[1].split("## 3.", 1)[0]
    out = {}
    for name, body in re.findall(r"`(\w+)\(([^`]*)\)`", section, flags=re.S):
        cols = []
        for part in re.split(r",\s*", " ".join(body.split())):
            col, typ = part.split(" ", 1)
            cols.append((col, typ.replace(" PRIMARY KEY", "")))
        out[name] = cols
    return out


# --- layout ----------------------------------------------------------------------------------


def test_information_schema_matches_contract_tables(con):
    for table in W.CONTRACT_TABLES:
        assert _columns(con, table.name) == list(table.columns), table.name
    assert _columns(con, W.CURRENT_SEGMENTS_VIEW) == list(W.SEGMENTS.columns)
    for table in W.EXTENSION_TABLES:
        assert [c for c, _ in _columns(con, table.name)] == table.column_names
    pks = con.execute(
        "SELECT table_name, constraint_column_names FROM duckdb_constraints() "
        "WHERE constraint_type = 'PRIMARY KEY'"
    ).fetchall()
    assert ("procedures", ["procedure_id"]) in pks and ("models", ["model_id"]) in pks


@pytest.mark.skipif(not CONTRACT_MD.exists(), reason=f"{CONTRACT_MD} not present")
def test_contract_tables_match_contract_md(con):
    spec = _contract_tables_from_markdown(CONTRACT_MD.read_text())
    assert list(spec) == [t.name for t in W.CONTRACT_TABLES]
    for name, cols in spec.items():
        # Extended, never renamed or removed: the contract's columns come first, in order.
        assert _columns(con, name)[: len(cols)] == cols, name
    assert _columns(con, W.CURRENT_SEGMENTS_VIEW) == spec["segments"]


def test_the_warehouses_transition_statuses_are_the_estimators_words():
    from tsc import types

    assert W.TRANSITION_STATUSES == types.STATUSES
    assert (W.TRANSITION_KEPT, W.TRANSITION_PRUNED, W.TRANSITION_COMPACTED) == (
        types.KEPT, types.PRUNED, types.COMPACTED)


def test_ensure_schema_is_idempotent(con):
    assert wh.ensure_schema(con) == wh.CURRENT_VERSION
    assert wh.ensure_schema(con) == wh.CURRENT_VERSION
    versions = [v for (v,) in con.execute("SELECT version FROM schema_version").fetchall()]
    assert sorted(versions) == [m.version for m in wh.MIGRATIONS]


# A frozen copy of the version-1 layout (before model_procedures), with procedure_details
# lacking its last column: the upgrade must add both and keep every row.
V1_DDL = """
CREATE TABLE procedures(procedure_id VARCHAR PRIMARY KEY, task VARCHAR, operator VARCHAR,
  skill VARCHAR, source_uri VARCHAR, source_sha256 VARCHAR, start_ns BIGINT, end_ns BIGINT,
  n_frames INTEGER, status VARCHAR, ingested_at TIMESTAMP);
CREATE TABLE rejected_recordings(source_uri VARCHAR, source_sha256 VARCHAR, reason VARCHAR,
  message VARCHAR, rejected_at TIMESTAMP);
CREATE TABLE models(model_id VARCHAR PRIMARY KEY, task VARCHAR, trained_at TIMESTAMP,
  is_current BOOLEAN, params JSON, n_procedures INTEGER, n_regimes INTEGER,
  n_transition_clusters INTEGER);
CREATE TABLE transition_clusters(model_id VARCHAR, cluster_id INTEGER, task VARCHAR,
  state_mean DOUBLE[], state_cov DOUBLE[], time_lo_s DOUBLE, time_hi_s DOUBLE,
  n_transitions INTEGER, n_procedures INTEGER, pruned BOOLEAN);
CREATE TABLE transitions(model_id VARCHAR, procedure_id VARCHAR, t_ns BIGINT, t_s DOUBLE,
  frame INTEGER, regime_from INTEGER, regime_to INTEGER, cluster_id INTEGER, status VARCHAR);
CREATE TABLE segments(model_id VARCHAR, procedure_id VARCHAR, task VARCHAR,
  segment_index INTEGER, start_ns BIGINT, end_ns BIGINT, start_frame INTEGER, end_frame INTEGER,
  duration_s DOUBLE, start_cluster_id INTEGER, end_cluster_id INTEGER);
CREATE TABLE schema_version(version INTEGER, applied_at TIMESTAMP);
CREATE TABLE procedure_details(procedure_id VARCHAR PRIMARY KEY, site VARCHAR, robot VARCHAR,
  started_at VARCHAR, duration_s DOUBLE, n_messages BIGINT, n_dropped_nonfinite BIGINT,
  n_duplicate_timestamps BIGINT, n_out_of_order BIGINT, salvage_note VARCHAR,
  topics VARCHAR[]);
CREATE TABLE evaluations(model_id VARCHAR, task VARCHAR, evaluated_at TIMESTAMP,
  n_procedures INTEGER, tsc_surgeme DOUBLE, surgeme_tsc DOUBLE, boundary_precision DOUBLE,
  boundary_recall DOUBLE, boundary_f1 DOUBLE, boundary_tolerance_s DOUBLE, nmi DOUBLE,
  edit_score DOUBLE, annotated_segments_mean DOUBLE, annotated_segments_sd DOUBLE,
  n_tsc_clusters INTEGER);
INSERT INTO schema_version VALUES (1, TIMESTAMP '2024-01-01 00:00:00');
INSERT INTO procedures VALUES
  ('a1', 'suturing', 'op', 'expert', '/r/a1.mcap', repeat('a', 64), 0, 10, 3, 'ok', NULL),
  ('a2', 'suturing', 'op', 'expert', '/r/a2.mcap', repeat('b', 64), 0, 10, 3, 'ok', NULL);
INSERT INTO procedure_details (procedure_id, site) VALUES ('a1', 'lab');
INSERT INTO models VALUES ('m_old', 'suturing', TIMESTAMP '2024-01-01', true, '{}', 1, 1, 0);
INSERT INTO segments VALUES ('m_old', 'a1', 'suturing', 0, 0, 10, 0, 3, 1e-8, NULL, NULL);
"""


def test_upgrade_from_v1_keeps_rows_and_backfills(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    c = duckdb.connect(str(root / wh.WAREHOUSE_FILE))
    c.execute(V1_DDL)
    c.close()
    with wh.writer(root) as con:
        assert wh.schema_version(con) == wh.CURRENT_VERSION
        assert _count(con, "procedures") == 2
        assert con.execute("SELECT site, has_annotations FROM procedure_details").fetchall() == [
            ("lab", None)
        ]
        # m_old segmented a1 only: a2 is new for suturing.
        assert wh.model_procedure_ids(con, "m_old") == ["a1"]
        assert wh.tasks_with_new_procedures(con) == ["suturing"]
        assert _count(con, "current_segments") == 1
        # columns added to evaluations since v1 are there, NULL in old rows
        assert _columns(con, "evaluations") == list(W.EVALUATIONS.columns)
    with wh.writer(root) as con:  # reopening changes nothing
        assert _count(con, "model_procedures") == 1
        assert _count(con, "schema_version") == 2


def test_upgrade_step_by_step_matches_fresh(tmp_path):
    c = duckdb.connect(str(tmp_path / "w.duckdb"))
    assert wh.ensure_schema(c, target_version=1) == 1
    assert not _columns(c, "model_procedures")
    assert wh.ensure_schema(c) == wh.CURRENT_VERSION
    for table in W.ALL_TABLES:
        assert _columns(c, table.name) == list(table.columns)
    c.close()


def test_newer_schema_version_is_refused(con):
    con.execute("INSERT INTO schema_version VALUES (?, now()::TIMESTAMP)", [999])
    with pytest.raises(RuntimeError, match="newer than this tsc-pipeline"):
        wh.ensure_schema(con)


def test_read_only_open_of_missing_warehouse_says_run_first(tmp_path):
    with pytest.raises(wh.WarehouseMissing, match=r"no warehouse at .*tsc-pipeline run"):
        wh.connect(tmp_path / "nowhere", read_only=True)
    assert not (tmp_path / "nowhere").exists()


# --- procedures and rejections ---------------------------------------------------------------


def test_record_procedure_inserts_or_replaces(con):
    p = procedure_row("p1", "suturing", start_ns=5 * NS, duration_s=3.0, operator="op")
    wh.record_procedure(con, p, {"site": "lab", "topics": ["/PSM1/measured_cp"]})
    wh.record_procedure(con, dict(p, operator="op2", status="salvaged"))
    rows = wh.procedures_for_task(con, "suturing")
    assert len(rows) == 1
    assert (rows[0]["operator"], rows[0]["status"]) == ("op2", "salvaged")
    assert rows[0]["ingested_at"] is not None
    assert _count(con, "procedure_details") == 0  # replaced without details
    wh.record_procedure(con, p, {"procedure_id": "p1", "topics": ["/PSM1/measured_cp"]})
    assert con.execute("SELECT topics FROM procedure_details").fetchall() == [
        (["/PSM1/measured_cp"],)
    ]
    shas, by_id = wh.known_sources(con)
    assert shas == {p["source_sha256"]} and by_id == {"p1": p["source_sha256"]}
    assert wh.procedures_for_task(con, "knot_tying") == []


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"status": "broken"}, "status 'broken' is not one of"),
        ({"task": None}, "task is required"),
        ({"source_sha256": "xyz"}, "not a hex sha256"),
        ({"start_ns": 10, "end_ns": 5}, "start_ns 10 is after end_ns 5"),
        ({"colour": "red"}, r"unknown column\(s\) \['colour'\]"),
        ({"n_frames": "many"}, "column n_frames"),
    ],
)
def test_record_procedure_rejects_bad_rows(con, change, message):
    p = procedure_row("p1", "suturing", start_ns=0, duration_s=1.0)
    with pytest.raises(ValueError, match=message):
        wh.record_procedure(con, dict(p, **change))
    assert _count(con, "procedures") == 0


def test_record_procedure_details_for_another_id_is_refused(con):
    p = procedure_row("p1", "suturing", start_ns=0, duration_s=1.0)
    with pytest.raises(ValueError, match="details row is for procedure 'p2'"):
        wh.record_procedure(con, p, {"procedure_id": "p2"})


def test_record_rejection_deduplicates_by_sha(con):
    row = {"source_uri": "/r/x.mcap", "source_sha256": "A" * 64, "reason": "empty",
           "message": "empty file"}
    assert wh.record_rejection(con, row) is True
    assert wh.record_rejection(con, dict(row, source_uri="/r/copy.mcap")) is False
    assert wh.record_rejection(con, dict(row, source_sha256="b" * 64)) is True
    no_sha = {"source_uri": "/r/gone.mcap", "reason": "unreadable", "message": "EACCES"}
    assert wh.record_rejection(con, no_sha) is True
    assert wh.record_rejection(con, no_sha) is False
    assert _count(con, "rejected_recordings") == 3
    assert _count(con, "rejected_recordings", "source_sha256 = ?", ["a" * 64]) == 1
    with pytest.raises(ValueError, match="reason 'bad' is not one of"):
        wh.record_rejection(con, dict(row, reason="bad"))


# --- publish ---------------------------------------------------------------------------------


def _two_procedures(con):
    procs = [procedure_row(f"p{i}", "suturing", start_ns=i * 100 * NS, duration_s=10.0)
             for i in (1, 2)]
    for p in procs:
        wh.record_procedure(con, p)
    trans, segs = [], []
    for p in procs:
        t, s = segmentation_rows(p, [(2.0, 0), (5.0, 1)], [(3.0, "pruned"), (4.0, "compacted")])
        trans += t
        segs += s
    return procs, cluster_rows("suturing", 2), trans, segs


def _model(model_id="m1", task="suturing"):
    return {"model_id": model_id, "task": task, "params": {"rho": 0.8}, "n_regimes": 3}


def test_publish_model_stores_everything_and_flips_current(con):
    procs, clusters, trans, segs = _two_procedures(con)
    ids = [p["procedure_id"] for p in procs]
    assert wh.tasks_with_new_procedures(con) == ["suturing"]
    wh.publish_model(con, _model("m1"), clusters, trans, segs, ids)
    assert wh.tasks_with_new_procedures(con) == []
    m = wh.current_model(con, "suturing")
    assert m["model_id"] == "m1" and m["params"] == {"rho": 0.8}
    assert (m["n_procedures"], m["n_transition_clusters"]) == (2, 2)
    assert _count(con, "transitions", "model_id = 'm1'") == 8
    assert _count(con, "current_segments") == 6
    cov = con.execute("SELECT state_cov FROM transition_clusters WHERE cluster_id = 1").fetchall()
    assert cov == [([1.0, 0.0, 0.0, 1.0],)]
    # A second model of the task replaces the first as current; arrow input works too.
    wh.publish_model(con, _model("m2"), pa.Table.from_pylist(clusters),
                     pa.Table.from_pylist(trans), pa.Table.from_pylist(segs), ids)
    assert wh.current_model(con, "suturing")["model_id"] == "m2"
    assert _count(con, "models", "task = 'suturing' AND is_current") == 1
    assert con.execute("SELECT DISTINCT model_id FROM current_segments").fetchall() == [("m2",)]
    assert _count(con, "segments") == 12
    # A new procedure makes the task need retraining again.
    wh.record_procedure(con, procedure_row("p3", "suturing", start_ns=900 * NS, duration_s=4.0))
    assert wh.tasks_with_new_procedures(con) == ["suturing"]


def test_publish_model_with_is_current_false_keeps_old_current(con):
    procs, clusters, trans, segs = _two_procedures(con)
    ids = [p["procedure_id"] for p in procs]
    wh.publish_model(con, _model("m1"), clusters, trans, segs, ids)
    wh.publish_model(con, dict(_model("m2"), is_current=False), clusters, trans, segs, ids)
    assert wh.current_model(con, "suturing")["model_id"] == "m1"


def _mutate(segs_or_trans, pid, index, **change):
    rows = [r for r in segs_or_trans if r["procedure_id"] == pid]
    rows[index].update(change)


def _bad_cases():
    """(description, mutation of (model, clusters, transitions, segments, ids), message)."""

    def seg(i, **kw):
        return lambda m, c, t, s, ids: _mutate(s, "p1", i, **kw)

    def tr(i, **kw):
        return lambda m, c, t, s, ids: _mutate(t, "p1", i, **kw)

    return [
        ("gap", seg(1, start_ns=100 * NS + 2 * NS + 1), "segments must be contiguous"),
        ("first start", seg(0, start_ns=100 * NS + 1), "first segment starts at"),
        ("last end", seg(2, end_ns=100 * NS + 9 * NS), "last segment ends at"),
        ("first start cluster", seg(0, start_cluster_id=0), "start_cluster_id must be NULL"),
        ("last end cluster", seg(2, end_cluster_id=1), "end_cluster_id must be NULL"),
        ("index", seg(0, segment_index=5), "segment_index must count 0..2"),
        ("boundary clusters", seg(1, start_cluster_id=1), "end_cluster_id 0 != start_cluster_id"),
        ("status", tr(0, status="maybe"), "transition status 'maybe'"),
        ("pruned with cluster", tr(2, cluster_id=0), "cluster_id must be NULL unless kept"),
        ("kept without cluster", tr(0, cluster_id=None), "has no cluster_id"),
        ("unknown cluster", tr(0, cluster_id=7), "cluster_id 7 is not a cluster"),
        ("boundary not kept", tr(1, t_ns=100 * NS + 6 * NS),
         "inner segment boundaries .* are not its kept transitions"),
        ("extra column", seg(0, colour="red"), r"unknown column\(s\) \['colour'\]"),
        ("wrong model id", seg(0, model_id="other"), "model_id is 'other', expected 'm1'"),
        ("unknown procedure", lambda m, c, t, s, ids: ids.append("nope"),
         r"procedure\(s\) \['nope'\] not in the procedures table"),
        ("rows of another procedure", lambda m, c, t, s, ids: ids.remove("p2"),
         r"(transitions|segments) of procedure\(s\) \['p2'\] not in procedure_ids"),
        ("no segments", lambda m, c, t, s, ids: [s.remove(r) for r in list(s)
                                                 if r["procedure_id"] == "p1"],
         "procedure 'p1': no segments"),
        ("duplicate cluster", lambda m, c, t, s, ids: c[1].update(cluster_id=0),
         "cluster_id must be set and unique"),
        ("cov size", lambda m, c, t, s, ids: c[0].update(state_cov=[1.0]),
         "state_cov has 1 values, expected 2"),
        ("n_procedures", lambda m, c, t, s, ids: m.update(n_procedures=5),
         "n_procedures 5 but 2 procedure_ids"),
    ]


@pytest.mark.parametrize(("case", "mutate", "message"), _bad_cases(),
                         ids=[c[0] for c in _bad_cases()])
def test_publish_model_validates_before_writing(con, case, mutate, message):
    procs, clusters, trans, segs = _two_procedures(con)
    ids = [p["procedure_id"] for p in procs]
    wh.publish_model(con, _model("m0"), clusters, trans, segs, ids)
    model, clusters, trans, segs = (copy.deepcopy(x) for x in (_model(), clusters, trans, segs))
    mutate(model, clusters, trans, segs, ids)
    with pytest.raises(ValueError, match=message):
        wh.publish_model(con, model, clusters, trans, segs, ids)
    for table in ("models", "transition_clusters", "transitions", "segments"):
        assert _count(con, table, "model_id = 'm1'") == 0, table
    assert wh.current_model(con, "suturing")["model_id"] == "m0"


def test_publish_model_twice_is_refused(con):
    procs, clusters, trans, segs = _two_procedures(con)
    ids = [p["procedure_id"] for p in procs]
    wh.publish_model(con, _model("m1"), clusters, trans, segs, ids)
    with pytest.raises(ValueError, match="'m1' is already published"):
        wh.publish_model(con, _model("m1"), clusters, trans, segs, ids)


def test_publish_model_rolls_back_when_an_insert_fails(con, monkeypatch):
    procs, clusters, trans, segs = _two_procedures(con)
    ids = [p["procedure_id"] for p in procs]
    wh.publish_model(con, _model("m1"), clusters, trans, segs, ids)
    real_insert = store._insert

    def failing_insert(c, table, data):
        if table is W.SEGMENTS:
            raise RuntimeError("disk full")
        real_insert(c, table, data)

    monkeypatch.setattr(store, "_insert", failing_insert)
    with pytest.raises(RuntimeError, match="disk full"):
        wh.publish_model(con, _model("m2"), clusters, trans, segs, ids)
    assert wh.current_model(con, "suturing")["model_id"] == "m1"
    assert _count(con, "models") == 1 and _count(con, "transitions", "model_id = 'm2'") == 0


def test_add_procedure_segmentation_replaces_and_marks_applied(con):
    procs, clusters, trans, segs = _two_procedures(con)
    wh.publish_model(con, _model("m1"), clusters, trans, segs, ["p1", "p2"])
    new = procedure_row("p3", "suturing", start_ns=900 * NS, duration_s=6.0)
    wh.record_procedure(con, new)
    t, s = segmentation_rows(new, [(1.0, 1)])
    wh.add_procedure_segmentation(con, "m1", "p3", t, s)
    t, s = segmentation_rows(new, [(1.0, 1), (3.0, 0)])
    wh.add_procedure_segmentation(con, "m1", "p3", t, s)
    assert _count(con, "current_segments", "procedure_id = 'p3'") == 3
    assert _count(con, "transitions", "procedure_id = 'p3'") == 2
    assert wh.model_procedure_ids(con, "m1", role="applied") == ["p3"]
    assert wh.model_procedure_ids(con, "m1") == ["p1", "p2"]
    assert wh.tasks_with_new_procedures(con) == ["suturing"]  # applied, not trained on
    with pytest.raises(ValueError, match="cluster_id 9 is not a cluster"):
        t, s = segmentation_rows(new, [(1.0, 9)])
        wh.add_procedure_segmentation(con, "m1", "p3", t, s)
    with pytest.raises(ValueError, match="model 'nope' is not in the warehouse"):
        wh.add_procedure_segmentation(con, "nope", "p3", t, s)


def test_record_evaluation_fills_task(con):
    procs, clusters, trans, segs = _two_procedures(con)
    wh.publish_model(con, _model("m1"), clusters, trans, segs, ["p1", "p2"])
    wh.record_evaluation(con, {"model_id": "m1", "n_procedures": 2, "boundary_f1": 0.75})
    assert con.execute("SELECT task, boundary_f1, evaluated_at IS NOT NULL FROM evaluations"
                       ).fetchall() == [("suturing", 0.75, True)]
    with pytest.raises(ValueError, match=r"unknown column\(s\) \['f2'\]"):
        wh.record_evaluation(con, {"model_id": "m1", "f2": 1.0})


def test_populate_sample_is_consistent(con):
    sample = populate(con)
    assert {r[0] for r in con.execute("SELECT task FROM models WHERE is_current").fetchall()} == {
        "suturing", "knot_tying"}
    assert sample.current("suturing") == "sut_m2"
    assert _count(con, "current_segments") == sum(
        len(sample.segments[m]) for m in ("sut_m2", "knot_m1"))


# --- lake views ------------------------------------------------------------------------------


def _expected_kinematics_columns():
    return list(L.PARTITION_COLUMNS) + KINEMATICS_NAMES


KINEMATICS_NAMES = L.KINEMATICS_SCHEMA.names


def _write_kinematics(root: Path, task: str, pid: str, n: int) -> None:
    d = root / L.LAKE_DIR / L.KINEMATICS_DIR / f"task={task}" / f"procedure_id={pid}"
    d.mkdir(parents=True)
    cols = {}
    for f in L.KINEMATICS_SCHEMA:
        if f.name == L.FRAME:
            cols[f.name] = pa.array(range(n), f.type)
        elif f.name == L.T_NS:
            cols[f.name] = pa.array([1_000 + i for i in range(n)], f.type)
        elif f.name == L.T_S:
            cols[f.name] = pa.array([i / 30 for i in range(n)], f.type)
        else:
            cols[f.name] = pa.nulls(n, f.type)
    pq.write_table(pa.table(cols, schema=L.KINEMATICS_SCHEMA), d / L.KINEMATICS_FILE)


def test_lake_views_empty_then_filled(tmp_path):
    root = tmp_path / "data"
    with wh.writer(root) as con:
        assert [c for c, _ in _columns(con, "kinematics")] == _expected_kinematics_columns()
        assert _count(con, "kinematics") == 0
        assert [c for c, _ in _columns(con, "features")][:2] == list(L.PARTITION_COLUMNS)
    _write_kinematics(root, "suturing", "001", 5)
    _write_kinematics(root, "knot_tying", "k2", 3)
    with wh.reader(root) as ro:  # read-only: temporary views see the new files
        rows = ro.execute("SELECT task, procedure_id, count(*) FROM kinematics "
                          "GROUP BY ALL ORDER BY 1").fetchall()
        assert rows == [("knot_tying", "k2", 3), ("suturing", "001", 5)]
    with wh.writer(root) as con:
        assert _columns(con, "kinematics")[:2] == [("task", "VARCHAR"),
                                                   ("procedure_id", "VARCHAR")]
        assert [c for c, _ in _columns(con, "kinematics")] == _expected_kinematics_columns()
        assert _count(con, "kinematics", "procedure_id = '001'") == 5


@pytest.mark.parametrize("damaged", ["first", "later"])
def test_a_damaged_lake_file_is_left_out_of_the_views_with_a_warning_not_fail_the_open(
        tmp_path, caplog, damaged):
    # The first file is the one the kinematics view binds; a later one cut short failed
    # only the queries that reached it.
    root = tmp_path / "data"
    for pid, n in (("001", 5), ("002", 3), ("003", 4)):
        _write_kinematics(root, "suturing", pid, n)
    pid = "001" if damaged == "first" else "002"
    bad = root / L.LAKE_DIR / L.KINEMATICS_DIR / "task=suturing" / f"procedure_id={pid}"
    whole = (bad / L.KINEMATICS_FILE).read_bytes()
    (bad / L.KINEMATICS_FILE).write_bytes(b"PAR1 damaged" if damaged == "first"
                                          else whole[: len(whole) // 2])
    for opened in (wh.writer, wh.reader):  # the reader finds the writer's views current
        with opened(root) as con:
            rows = con.execute("SELECT procedure_id, count(*) FROM kinematics GROUP BY ALL "
                               "ORDER BY 1").fetchall()
        assert rows == [(p, n) for p, n in (("001", 5), ("002", 3), ("003", 4)) if p != pid]
    assert f"lake file {bad / L.KINEMATICS_FILE} cannot be read as Parquet: left out of the " \
        "'kinematics' view" in caplog.text


def test_the_lake_signature_follows_every_file_added_replaced_or_removed(tmp_path):
    import os
    import shutil

    from warehouse.views import lake_signature

    root = tmp_path / "data"
    empty = lake_signature(root)
    _write_kinematics(root, "suturing", "001", 5)
    one = lake_signature(root)
    assert one != empty and lake_signature(root) == one
    proc = root / L.LAKE_DIR / L.KINEMATICS_DIR / "task=suturing" / "procedure_id=001"
    before = os.stat(proc).st_mtime_ns
    (proc / "new.tmp").write_bytes(b"x")
    os.replace(proc / "new.tmp", proc / L.KINEMATICS_FILE)  # as ingest.lake replaces a file
    os.utime(proc, ns=(before + 1, before + 1))  # a coarse clock still moves by one tick
    replaced = lake_signature(root)
    assert replaced != one
    shutil.rmtree(proc)
    assert lake_signature(root) not in (one, replaced)
    moved = tmp_path / "moved"
    shutil.copytree(root, moved)
    assert lake_signature(moved) != lake_signature(root)


def test_an_unchanged_lake_is_not_read_again_when_the_warehouse_opens(tmp_path, monkeypatch):
    from warehouse import views

    root = tmp_path / "data"
    _write_kinematics(root, "suturing", "001", 5)
    made = []
    real = views._view_sql
    monkeypatch.setattr(views, "_view_sql", lambda name, *a, **k: made.append(name)
                        or real(name, *a, **k))
    with wh.writer(root):
        pass
    assert made == ["kinematics", "features"]
    with wh.writer(root) as con:
        assert _count(con, "kinematics") == 5
    with wh.reader(root) as ro:  # the persistent views are current: no temporary ones
        assert _count(ro, "kinematics") == 5
    assert made == ["kinematics", "features"]
    _write_kinematics(root, "suturing", "002", 3)
    with wh.reader(root) as ro:
        assert _count(ro, "kinematics") == 8
    assert made == ["kinematics", "features"] * 2
    with wh.writer(root) as con:
        assert _count(con, "kinematics") == 8
    assert made == ["kinematics", "features"] * 3


# --- reads (the reports' lookups) and same-process modes ----------------------------------------


def test_reads_return_one_models_rows(con):
    from warehouse import reads

    sample = populate(con)
    assert reads.model_row(con, "sut_m2")["task"] == "suturing"
    assert reads.model_row(con, "nope") is None
    assert [c["cluster_id"] for c in reads.model_clusters(con, "sut_m2")] == [0, 1, 2, 3]
    segs = reads.model_segments(con, "sut_m2")
    assert len(segs) == len(sample.segments["sut_m2"])
    assert [s["segment_index"] for s in reads.model_segments(con, "sut_m2", "sut_01")] == [0, 1,
                                                                                           2, 3]
    ts = reads.model_transitions(con, "sut_m2", "sut_01")
    assert [t["t_ns"] for t in ts] == sorted(t["t_ns"] for t in ts)
    assert [p["procedure_id"] for p in reads.segmented_procedures(con, "sut_m1")] == [
        "sut_01", "sut_02", "sut_03", "sut_04"]
    p = sample.procedures[0]
    assert reads.procedure_by_sha256(con, p["source_sha256"])["procedure_id"] == "sut_01"
    assert reads.procedure_row(con, "knot_02")["operator"] == "op_b"
    wh.record_evaluation(con, {"model_id": "sut_m2", "nmi": 0.5})
    assert reads.latest_evaluation(con, "sut_m2")["nmi"] == 0.5


def test_same_process_other_mode_is_a_clear_error(tmp_path):
    with wh.writer(tmp_path):
        with pytest.raises(wh.WarehouseBusy, match="already open in this process"):
            wh.connect(tmp_path, read_only=True, wait_s=0)


# --- property: the segment validator accepts every well-formed segmentation, and no other ------

@settings(max_examples=40, deadline=None)
@given(
    times=st.lists(st.integers(1, 299), unique=True, max_size=12).map(sorted),
    data=st.data(),
)
def test_the_segment_validator_accepts_a_well_formed_segmentation_and_refuses_a_broken_one(
        times, data):
    proc = procedure_row("p", "suturing", start_ns=10 * NS, duration_s=10.0)
    kept = [(t / 30, k % 3) for k, t in enumerate(times)]
    trans, segs = segmentation_rows(proc, kept)
    store._check_procedure_segmentation(proc, copy.deepcopy(segs), trans, {0, 1, 2})
    # Move one boundary by 1 ns (a gap or overlap), or drop one segment: always refused.
    i = data.draw(st.integers(0, len(segs) - 1))
    broken = copy.deepcopy(segs)
    if data.draw(st.booleans()) or len(segs) == 1:
        broken[i]["start_ns"] += 1 if i else -1
    else:
        del broken[i]
    with pytest.raises(ValueError, match="procedure 'p'"):
        store._check_procedure_segmentation(proc, broken, trans, {0, 1, 2})


def test_make_model_current_and_tasks_with_other_params(tmp_path):
    from warehouse.testing import populate

    with wh.writer(tmp_path) as con:
        populate(con)
        cur = {t: wh.current_model(con, t)["model_id"] for t in ("suturing", "knot_tying")}
        assert cur["suturing"] == "sut_m2"
        params = wh.current_model(con, "suturing")["params"]
        # the same parameters: nothing differs; another rho: the task is listed
        same = {k: params.get(k) for k in ("rho", "delta")}
        assert "suturing" not in wh.tasks_with_other_params(con, same, ["rho", "delta"])
        other = dict(same, rho=(same.get("rho") or 0.0) + 0.1)
        assert "suturing" in wh.tasks_with_other_params(con, other, ["rho", "delta"])
        wh.make_model_current(con, "sut_m1")
        assert wh.current_model(con, "suturing")["model_id"] == "sut_m1"
        assert con.execute("SELECT count(*) FROM models WHERE task = 'suturing' AND is_current"
                           ).fetchall() == [(1,)]
        assert wh.current_model(con, "knot_tying")["model_id"] == cur["knot_tying"]
        with pytest.raises(ValueError, match="'nope' is not in the warehouse"):
            wh.make_model_current(con, "nope")
