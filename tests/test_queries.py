"""Named queries on a small warehouse whose answers are recomputed here in Python."""

from __future__ import annotations

import csv
import io
import json
import statistics
from collections import defaultdict

import pyarrow as pa
import pytest

import warehouse as wh
from warehouse.testing import NS, populate

EXPECTED_QUERIES = {
    "segment_duration_by_skill",
    "unusual_segment_counts",
    "transition_cluster_traffic",
    "procedure_timeline",
    "loop_time_by_operator",
    "rejections_by_reason",
    "model_history",
    "switches_found",
    "region_visits",
    "cluster_agreement",
    "cluster_stability",
    "segments_per_task",
    "current_models",
}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("q") / "data"
    with wh.writer(root) as con:
        sample = populate(con)
    con = wh.connect(root, read_only=True)
    yield con, sample
    con.close()


def _current_segments(sample):
    return [s for t in ("suturing", "knot_tying") for s in sample.segments[sample.current(t)]]


def test_list_queries_and_descriptions():
    assert set(wh.list_queries()) == EXPECTED_QUERIES  # a new query is listed here and tested
    for name in wh.list_queries():
        assert len(wh.query_description(name)) > 20, name
    assert wh.query_params("procedure_timeline") == ["procedure_id"]
    with pytest.raises(ValueError, match="no query named 'nope'; known queries: "):
        wh.query_sql("nope")


def test_every_query_runs_and_names_each_of_its_columns_once(built):
    con, _ = built
    for name in wh.list_queries():
        params = {p: "sut_01" for p in wh.query_params(name)}
        table = wh.run_named_query(con, name, params)
        assert table.num_columns > 0, name
        assert len(set(table.column_names)) == table.num_columns, name


def test_segments_per_task_counts_the_current_models_segments(built):
    con, sample = built
    rows = wh.run_named_query(con, "segments_per_task").to_pylist()
    assert [r["task"] for r in rows] == ["knot_tying", "suturing"]
    for r in rows:
        segs = sample.segments[sample.current(r["task"])]
        assert r["procedures"] == len({s["procedure_id"] for s in segs})
        assert r["segments"] == len(segs)
        assert r["mean_duration_s"] == pytest.approx(
            round(statistics.mean(s["duration_s"] for s in segs), 2))


def test_current_models_lists_one_model_per_task_the_last_published(built):
    con, sample = built
    rows = wh.run_named_query(con, "current_models").to_pylist()
    assert [(r["task"], r["model_id"]) for r in rows] == [
        ("knot_tying", sample.current("knot_tying")), ("suturing", sample.current("suturing"))]
    for r in rows:
        segs = sample.segments[r["model_id"]]
        assert r["n_procedures"] == len({s["procedure_id"] for s in segs})
        assert r["n_regimes"] == 4 and r["empty_reason"] is None


def test_segment_duration_by_skill(built):
    con, sample = built
    procs = {p["procedure_id"]: p for p in sample.procedures}
    groups = defaultdict(list)
    for s in _current_segments(sample):
        groups[(s["task"], procs[s["procedure_id"]]["skill"])].append(s["duration_s"])
    got = {(r["task"], r["skill"]): r for r in
           wh.run_named_query(con, "segment_duration_by_skill").to_pylist()}
    assert set(got) == set(groups)
    for key, durations in groups.items():
        assert got[key]["n_segments"] == len(durations)
        assert got[key]["mean_duration_s"] == pytest.approx(statistics.mean(durations))
    # The superseded model (2 segments per procedure) is not counted.
    assert got[("suturing", "novice")]["n_segments"] == 12


def test_unusual_segment_counts_flags_the_outlier(built):
    con, sample = built
    rows = wh.run_named_query(con, "unusual_segment_counts").to_pylist()
    assert [(r["task"], r["procedure_id"], r["n_segments"]) for r in rows] == [
        ("suturing", "sut_09", 10)
    ]
    counts = [4] * 8 + [10]
    z = (10 - statistics.mean(counts)) / statistics.stdev(counts)
    assert rows[0]["z"] == pytest.approx(z)
    assert rows[0]["z_outlier"] and rows[0]["iqr_outlier"]


def test_transition_cluster_traffic_counts_the_procedures_through_each_current_cluster(built):
    con, sample = built
    rows = wh.run_named_query(con, "transition_cluster_traffic").to_pylist()
    got = {(r["task"], r["cluster_id"]): r for r in rows}
    assert {r["model_id"] for r in rows} == {"sut_m2", "knot_m1"}
    expected = defaultdict(set)
    for task in ("suturing", "knot_tying"):
        for t in sample.transitions[sample.current(task)]:
            if t["status"] == "kept":
                expected[(task, t["cluster_id"])].add(t["procedure_id"])
    for key, r in got.items():
        assert r["n_procedures_through"] == len(expected.get(key, ())), key
    assert got[("suturing", 3)]["n_procedures_through"] == 0  # a cluster nobody crosses
    assert got[("suturing", 0)]["share_of_procedures"] == pytest.approx(1.0)


def test_region_visits_lists_a_regions_slots_in_visit_order_with_their_segments(built):
    con, sample = built
    rows = wh.run_named_query(con, "region_visits").to_pylist()
    model = sample.current("suturing")
    assert [(r["model_id"], r["slot_region"], r["slot_rank"], r["cluster_id"]) for r in rows] \
        == [(model, 1, 1, 1), (model, 1, 2, 2)]  # knot tying's model has no slot
    for r in rows:
        kept = [t for t in sample.transitions[model]
                if t["status"] == "kept" and t["cluster_id"] == r["cluster_id"]]
        durations = [s["duration_s"] for s in sample.segments[model]
                     if s["start_cluster_id"] == r["cluster_id"]]
        assert r["n_procedures"] == len({t["procedure_id"] for t in kept})
        assert r["median_start_s"] == pytest.approx(statistics.median(t["t_s"] for t in kept))
        assert r["median_duration_s"] == pytest.approx(statistics.median(durations))
        q25, _, q75 = statistics.quantiles(durations, n=4, method="inclusive")
        assert (r["duration_q25_s"], r["duration_q75_s"]) == (pytest.approx(q25),
                                                              pytest.approx(q75))


def test_procedure_timeline_lists_a_procedures_segments_and_named_queries_check_parameters(built):
    con, sample = built
    rows = wh.run_named_query(con, "procedure_timeline", {"procedure_id": "sut_04"}).to_pylist()
    assert [(r["segment_index"], r["start_s"], r["end_s"]) for r in rows] == [
        (0, 0.0, 2.0), (1, 2.0, 4.0), (2, 4.0, 6.0), (3, 6.0, 13.0)
    ]
    assert [r["n_compacted_inside"] for r in rows] == [0, 0, 2, 1]
    assert [r["n_pruned_inside"] for r in rows] == [0, 1, 0, 0]
    assert {r["model_id"] for r in rows} == {"sut_m2"}
    assert wh.run_named_query(con, "procedure_timeline", {"procedure_id": "none"}).num_rows == 0
    with pytest.raises(ValueError, match=r"needs parameter\(s\) \$procedure_id"):
        wh.run_named_query(con, "procedure_timeline")
    with pytest.raises(ValueError, match="takes no parameter"):
        wh.run_named_query(con, "rejections_by_reason", {"x": 1})


def _loop_time(transitions, end_ns):
    """Python restatement of the definition in loop_time_by_operator.sql."""
    ts = sorted(transitions, key=lambda t: t["t_ns"])
    total, i = 0, 0
    while i < len(ts):
        if ts[i]["status"] != "compacted":
            i += 1
            continue
        start = ts[i]["t_ns"]
        while i < len(ts) and ts[i]["status"] == "compacted":
            i += 1
        total += (ts[i]["t_ns"] if i < len(ts) else end_ns) - start
    return total


def test_loop_time_by_operator(built):
    con, sample = built
    procs = {p["procedure_id"]: p for p in sample.procedures}
    per_op = defaultdict(int)
    for task in ("suturing", "knot_tying"):
        by_proc = defaultdict(list)
        for t in sample.transitions[sample.current(task)]:
            by_proc[t["procedure_id"]].append(t)
        for pid, ts in by_proc.items():
            per_op[procs[pid]["operator"]] += _loop_time(ts, procs[pid]["end_ns"])
    rows = wh.run_named_query(con, "loop_time_by_operator").to_pylist()
    assert [r["operator"] for r in rows] == ["op_a", "op_b", "op_c"]
    assert [r["rank"] for r in rows] == [1, 2, 3]
    for r in rows:
        assert r["loop_time_s"] == pytest.approx(per_op[r["operator"]] / NS)
    assert rows[0]["loop_time_s"] == pytest.approx(10.5)  # 3 loops of 1.5 s + one of 6 s
    assert rows[0]["n_loops"] == 4


def test_rejections_by_reason_counts_rejected_files_per_reason_with_an_example(built):
    con, sample = built
    rows = wh.run_named_query(con, "rejections_by_reason").to_pylist()
    assert [(r["reason"], r["n_files"]) for r in rows] == [("empty", 2), ("not_mcap", 1)]
    assert rows[1]["example_uri"] == "/recordings/notes.mcap"


def test_run_sql_and_errors(built):
    con, _ = built
    t = wh.run_sql(con, "SELECT task, count(*) AS n FROM procedures GROUP BY task ORDER BY task")
    assert t.to_pylist() == [{"task": "knot_tying", "n": 3}, {"task": "suturing", "n": 9}]
    with pytest.raises(wh.QueryError, match="read-only"):
        wh.run_sql(con, "DELETE FROM procedures")
    with pytest.raises(wh.QueryError, match="query failed: .*no_such_table"):
        wh.run_sql(con, "SELECT * FROM no_such_table")
    with pytest.raises(wh.QueryError, match="empty SQL"):
        wh.run_sql(con, "  ")


def test_format_table_csv_json():
    t = pa.table({
        "name": ["a", None],
        "x": [1.5, float("nan")],
        "n": pa.array([1, 22], pa.int64()),
        "v": [[1.0, 2.0], None],
    })
    text = wh.format_table(t, "table").splitlines()
    assert text[0].split() == ["name", "x", "n", "v"]
    assert text[2].split() == ["a", "1.5", "1", "[1.0,", "2.0]"]
    assert text[3].split()[0] == "NULL"
    assert text[-1] == "(2 rows)"
    rows = list(csv.reader(io.StringIO(wh.format_table(t, "csv"))))
    assert rows[0] == ["name", "x", "n", "v"] and rows[1] == ["a", "1.5", "1", "[1.0, 2.0]"]
    assert rows[2][0] == "" and rows[2][3] == ""
    data = json.loads(wh.format_table(t, "json"))
    assert data[0] == {"name": "a", "x": 1.5, "n": 1, "v": [1.0, 2.0]}
    assert data[1]["x"] is None  # NaN is not JSON
    with pytest.raises(ValueError, match="unknown format 'xml'"):
        wh.format_table(t, "xml")


def test_format_table_of_a_query_result(built):
    con, _ = built
    out = wh.format_table(wh.run_named_query(con, "rejections_by_reason"), "json")
    assert [r["reason"] for r in json.loads(out)] == ["empty", "not_mcap"]
    assert "T" in json.loads(out)[0]["last_rejected_at"]  # ISO 8601 timestamps


def test_model_history_lists_every_model_with_its_latest_evaluation(tmp_path):
    with wh.writer(tmp_path) as con:
        populate(con)
        wh.record_evaluation(con, {"model_id": "sut_m2", "boundary_f1": 0.5})
        wh.record_evaluation(con, {"model_id": "sut_m2", "boundary_f1": 0.75,
                                   "tsc_surgeme": 0.77, "window_tsc_surgeme": 0.07})
        rows = wh.run_named_query(con, "model_history").to_pylist()
    assert [(r["task"], r["model_id"], r["is_current"]) for r in rows] == [
        ("knot_tying", "knot_m1", True), ("suturing", "sut_m2", True),
        ("suturing", "sut_m1", False),
    ]
    assert rows[1]["boundary_f1"] == 0.75  # the latest evaluation
    assert (rows[1]["tsc_surgeme"], rows[1]["surgeme_tsc"]) == (0.77, None)
    assert (rows[2]["n_segmented"], rows[2]["boundary_f1"]) == (4, None)


def test_switches_found_shows_the_current_models_latest_evaluation_beside_the_previous(
        tmp_path):
    def pair(before, after, n, found):
        return {"before_gesture": before, "after_gesture": after, "n_switches": n,
                "n_found": found, "boundary_tolerance_s": 1.0}

    at = [f"2026-12-0{d} 03:00:00" for d in (1, 2, 3)]
    with wh.writer(tmp_path) as con:
        populate(con)
        wh.record_evaluation(con, {"model_id": "sut_m1", "evaluated_at": at[0]},
                             [pair("G2", "G3", 10, 1), pair("G3", "G6", 8, 6)])
        wh.record_evaluation(con, {"model_id": "sut_m2", "evaluated_at": at[1]},
                             [pair("G2", "G3", 10, 9)])  # superseded by the next one
        wh.record_evaluation(con, {"model_id": "sut_m2", "evaluated_at": at[2]},
                             [pair("G2", "G3", 12, 3), pair("G3", "G6", 8, 8),
                              pair("G1", "G5", 2, 1)])
        rows = wh.run_named_query(con, "switches_found").to_pylist()
    got = [(r["task"], r["model_id"], r["before_gesture"], r["after_gesture"], r["n_switches"],
            r["n_found"], r["recall"], r["previous_recall"]) for r in rows]
    assert got == [  # knot_m1, never evaluated, has no row
        ("suturing", "sut_m2", "G2", "G3", 12, 3, 0.25, 0.1),
        ("suturing", "sut_m2", "G3", "G6", 8, 8, 1.0, 0.75),
        ("suturing", "sut_m2", "G1", "G5", 2, 1, 0.5, None),
    ]


def test_cluster_agreement_shows_each_kept_cluster_of_the_current_models_latest_evaluation(
        tmp_path):
    def agreement(cid, none, one, several):
        return {"cluster_id": cid, "n_procedures": none + one + several, "n_no_switch": none,
                "n_one_switch": one, "n_several_switches": several, "boundary_tolerance_s": 1.0}

    at = [f"2026-12-0{d} 03:00:00" for d in (1, 2, 3)]
    with wh.writer(tmp_path) as con:
        populate(con)
        wh.record_evaluation(con, {"model_id": "sut_m1", "evaluated_at": at[0]},
                             clusters=[agreement(0, 0, 4, 0)])  # not the current model
        wh.record_evaluation(con, {"model_id": "sut_m2", "evaluated_at": at[1]},
                             clusters=[agreement(0, 9, 0, 0)])  # superseded by the next one
        wh.record_evaluation(con, {"model_id": "sut_m2", "evaluated_at": at[2]},
                             clusters=[agreement(2, 1, 8, 0), agreement(0, 2, 6, 1),
                                       agreement(1, 6, 3, 0)])
        rows = wh.run_named_query(con, "cluster_agreement").to_pylist()
    got = [(r["task"], r["model_id"], r["cluster_id"], r["time_lo_s"], r["slot_region"],
            r["slot_rank"], r["n_procedures"], r["n_one_switch"], r["share_one_switch"])
           for r in rows]
    assert got == [  # in time order; knot_m1, never evaluated, has no row
        ("suturing", "sut_m2", 0, 0.0, None, None, 9, 6, pytest.approx(6 / 9)),
        ("suturing", "sut_m2", 1, 1.0, 1, 1, 9, 3, pytest.approx(3 / 9)),
        ("suturing", "sut_m2", 2, 2.0, 1, 2, 9, 8, pytest.approx(8 / 9)),
    ]


def test_a_query_on_a_warehouse_an_older_version_made_says_which_tables_it_lacks(tmp_path):
    # query is read-only, so it cannot add the tables a newer version brought; it must say so
    # rather than only "Table with name cluster_stability does not exist".
    from warehouse.queries import QueryError, run_named_query, run_sql

    root = tmp_path / "data"
    with wh.writer(root) as con:
        con.execute("DROP TABLE cluster_stability")
    con = wh.connect(root, read_only=True)
    try:
        with pytest.raises(QueryError, match=r"lacks cluster_stability: the next "
                                             r"`tsc-pipeline run` on it adds them"):
            run_named_query(con, "cluster_stability")
        with pytest.raises(QueryError) as e:
            run_sql(con, "SELECT * FROM no_such_table")
        assert "no_such_table" in str(e.value) and "lacks" not in str(e.value)  # unrelated
    finally:
        con.close()
    with wh.writer(root) as con:  # a writer brings it up to date
        assert "cluster_stability" not in wh.schema.missing_tables(con)
