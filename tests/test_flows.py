"""Flows: the pure conversions (fitted model -> warehouse rows, model files, runners, summary)
and, marked slow, the real Prefect flows end to end on simulator recordings of two tasks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from flows.artifacts import (
    ProcedureClock,
    load_model,
    model_id_for,
    model_path,
    model_to_rows,
    save_model_atomic,
)
from flows.model_store import ModelFormatError
from flows.runners import make_task_runner
from flows.summary import Rejection, RunSummary, TaskTraining, format_summary
from schemas.warehouse import (
    MODELS,
    PRUNED_BY_RHO,
    PRUNED_BY_TRANSIENT_MERGE,
    SEGMENTS,
    TRANSITION_CLUSTERS,
    TRANSITIONS,
)
from tsc.types import Segment, TransitionCluster, TransitionState

S = 1_000_000_000


def _clock(pid: str, n: int, start_ns: int, offset_ns: int = 0) -> ProcedureClock:
    # 10 Hz feature rows; the kinematics grid starts offset_ns after the first message.
    t = start_ns + offset_ns + np.arange(n, dtype=np.int64) * (S // 10)
    return ProcedureClock(pid, start_ns, int(t[-1]) + S // 100, t, np.arange(n), n)


def _ts(demo, frame, status, cluster, time=0.0):
    return TransitionState(demo, frame, time, 0, 1, status, cluster, np.zeros(2))


def _fake_model():
    states = [
        _ts(0, 30, "kept", 0), _ts(0, 12, "pruned", None), _ts(0, 60, "kept", 1),
        _ts(1, 25, "kept", 0), _ts(1, 40, "compacted", None),
    ]
    clusters = [
        TransitionCluster(0, np.array([1.0, 2.0]), np.array([[1.0, 0.1], [0.2, 2.0]]),
                          2.5, 3.0, 2, 2, False),
        TransitionCluster(1, np.array([0.0, 0.0]), np.eye(2), 6.0, 6.0, 1, 1, False),
        TransitionCluster(2, np.array([5.0, 5.0]), np.eye(2), 1.0, 1.0, 1, 1, True),
    ]
    return SimpleNamespace(
        transitions_=[np.array([30, 60]), np.array([25])],
        transition_states_=states,
        clusters_=clusters,
        segments_=[[Segment(0, 30, None, 0), Segment(30, 60, 0, 1), Segment(60, 80, 1, None)],
                   [Segment(0, 25, None, 0), Segment(25, 50, 0, None)]],
        n_regimes_=4,
    )


def test_model_to_rows_segments_cover_each_procedure_half_open():
    clocks = [_clock("p0", 80, 10 * S, offset_ns=5_000_000), _clock("p1", 50, 99 * S)]
    rows = model_to_rows(_fake_model(), model_id="m1", task="suturing",
                         params={"rho": 0.8}, clocks=clocks)
    for clock in clocks:
        segs = [s for s in rows.segments if s["procedure_id"] == clock.procedure_id]
        assert [s["segment_index"] for s in segs] == list(range(len(segs)))
        assert segs[0]["start_ns"] == clock.start_ns
        assert segs[-1]["end_ns"] == clock.end_ns
        assert all(a["end_ns"] == b["start_ns"] for a, b in zip(segs, segs[1:], strict=False))
        assert all(s["end_ns"] > s["start_ns"] for s in segs)
        assert segs[0]["start_cluster_id"] is None and segs[-1]["end_cluster_id"] is None
        for s in segs:
            assert s["duration_s"] == pytest.approx((s["end_ns"] - s["start_ns"]) / 1e9)
    p0 = [s for s in rows.segments if s["procedure_id"] == "p0"]
    # Inner boundaries are exactly the kept transitions, on the kinematics clock.
    assert [s["start_ns"] for s in p0[1:]] == [int(clocks[0].t_ns[30]), int(clocks[0].t_ns[60])]
    assert [(s["start_cluster_id"], s["end_cluster_id"]) for s in p0] == [
        (None, 0), (0, 1), (1, None)]
    assert [s["start_frame"] for s in p0] == [0, 30, 60] and p0[-1]["end_frame"] == 80


def test_the_last_segment_ends_at_the_procedures_last_lake_frame_when_rows_are_strided():
    # The model reads every 3rd lake row of 242: its last row is frame 240, the span's
    # last frames 240 and 241 are still the last segment's.
    from flows.artifacts import procedure_segments

    t = 10 * S + np.arange(81, dtype=np.int64) * (S // 10)
    clock = ProcedureClock("p", 10 * S, int(t[-1]) + S // 15, t, np.arange(81) * 3, 242)
    segs = procedure_segments("m", "suturing", clock, [(30, 0)])
    assert [(r["start_frame"], r["end_frame"]) for r in segs] == [(0, 90), (90, 242)]


def test_model_to_rows_transitions_clusters_and_model_row():
    clocks = [_clock("p0", 80, 10 * S, offset_ns=5_000_000), _clock("p1", 50, 99 * S)]
    rows = model_to_rows(_fake_model(), model_id="m1", task="suturing",
                         params={"rho": 0.8, "delta": 2.0}, clocks=clocks)
    assert list(rows.model) == MODELS.column_names
    assert list(rows.clusters[0]) == TRANSITION_CLUSTERS.column_names
    assert list(rows.transitions[0]) == TRANSITIONS.column_names
    assert list(rows.segments[0]) == SEGMENTS.column_names
    assert rows.model["n_procedures"] == 2 and rows.model["n_regimes"] == 4
    assert rows.model["n_transition_clusters"] == 2  # the pruned cluster does not count
    by_status = {(t["procedure_id"], t["frame"]): t for t in rows.transitions}
    assert len(by_status) == 5
    pruned = by_status[("p0", 12)]
    assert pruned["status"] == "pruned" and pruned["cluster_id"] is None
    kept = by_status[("p0", 30)]
    assert kept["cluster_id"] == 0
    assert kept["t_ns"] == 10 * S + 5_000_000 + 3 * S
    assert kept["t_s"] == pytest.approx(3.005)
    c0 = rows.clusters[0]
    assert c0["state_cov"] == [1.0, 0.1, 0.2, 2.0]  # row-major
    assert c0["n_procedures"] == 2 and c0["time_lo_s"] == 2.5


def test_each_pruned_cluster_says_which_rule_pruned_it():
    clocks = [_clock("p0", 80, 10 * S), _clock("p1", 50, 99 * S)]
    model = _fake_model()
    model.clusters_.append(TransitionCluster(3, np.zeros(2), np.eye(2), 7.0, 8.0, 2, 2, True))
    model.thinned_clusters_ = [3]  # fitted on both procedures, left under rho by the merge
    rows = model_to_rows(model, model_id="m1", task="suturing", params={}, clocks=clocks)
    by = {c["cluster_id"]: c["pruned_by"] for c in rows.clusters}
    assert by == {0: None, 1: None, 2: PRUNED_BY_RHO, 3: PRUNED_BY_TRANSIENT_MERGE}
    del model.thinned_clusters_  # a model file written before the merge's pruning
    rows = model_to_rows(model, model_id="m1", task="suturing", params={}, clocks=clocks)
    assert [c["pruned_by"] for c in rows.clusters] == [None, None, PRUNED_BY_RHO, PRUNED_BY_RHO]


def test_the_slots_of_a_region_are_published_with_their_region_and_visit_order():
    clocks = [_clock("p0", 80, 10 * S), _clock("p1", 50, 99 * S)]
    model = _fake_model()
    # clusters 4 and 5 are the second and the first visit of one region (repeat_split=order);
    # the first was pruned, and still names the region and takes rank 1
    model.clusters_ += [
        TransitionCluster(4, np.zeros(2), np.eye(2), 6.0, 7.0, 2, 2, False,
                          fraction_lo=0.5, fraction_hi=0.7, region=17),
        TransitionCluster(5, np.zeros(2), np.eye(2), 2.0, 3.0, 1, 1, True,
                          fraction_lo=0.1, fraction_hi=0.3, region=17),
    ]
    rows = model_to_rows(model, model_id="m1", task="suturing", params={}, clocks=clocks)
    by = {c["cluster_id"]: (c["slot_region"], c["slot_rank"]) for c in rows.clusters}
    assert by == {0: (None, None), 1: (None, None), 2: (None, None), 4: (5, 2), 5: (5, 1)}


def test_cluster_windows_are_published_in_recorded_time():
    """transition_clusters.time_lo_s/time_hi_s are seconds from the procedure's start on the
    recording's clock (TransitionCluster.time_*_recorded), like transitions.t_s, not the
    loop-compaction-shifted clock segment() uses: here cluster 0's members come after a
    compacted loop, so the shifted window (1.0-1.5 s) is earlier than its kept transitions
    (t_s 3.0 and 2.5 s), and the recorded window (2.4-3.1 s) holds them."""
    model = _fake_model()
    model.clusters_[0] = TransitionCluster(
        0, np.array([1.0, 2.0]), np.eye(2), 1.0, 1.5, 2, 2, False,
        time_lo_recorded=2.4, time_hi_recorded=3.1)
    clocks = [_clock("p0", 80, 10 * S), _clock("p1", 50, 99 * S)]
    rows = model_to_rows(model, model_id="m1", task="suturing", params={}, clocks=clocks)
    win = {c["cluster_id"]: (c["time_lo_s"], c["time_hi_s"]) for c in rows.clusters}
    assert win[0] == (2.4, 3.1)
    kept = [t for t in rows.transitions if t["cluster_id"] == 0]
    assert sorted(t["t_s"] for t in kept) == pytest.approx([2.5, 3.0])
    assert all(win[0][0] <= t["t_s"] <= win[0][1] for t in kept)
    # A cluster without a separate recorded window (no loop before its members, or a model
    # pickled before the field existed) publishes its one window.
    assert win[1] == (6.0, 6.0)
    old = TransitionCluster(1, np.zeros(2), np.eye(2), 6.0, 6.5, 1, 1, False)
    old.time_lo_recorded = old.time_hi_recorded = None
    model.clusters_[1] = old
    rows = model_to_rows(model, model_id="m1", task="suturing", params={}, clocks=clocks)
    assert (rows.clusters[1]["time_lo_s"], rows.clusters[1]["time_hi_s"]) == (6.0, 6.5)


def test_model_to_rows_rejects_mismatched_clocks():
    with pytest.raises(ValueError, match="fitted on 2 demos but 1 procedure clocks"):
        model_to_rows(_fake_model(), model_id="m", task="t", params={},
                      clocks=[_clock("p0", 80, 0)])
    with pytest.raises(ValueError, match="outside procedure p1"):
        model_to_rows(_fake_model(), model_id="m", task="t", params={},
                      clocks=[_clock("p0", 80, 0), _clock("p1", 30, 0)])


def test_boundary_at_first_instant_is_merged_not_empty():
    clock = _clock("p", 20, 0)
    model = SimpleNamespace(
        transitions_=[np.array([0, 5, 5])],
        transition_states_=[_ts(0, 0, "kept", 3), _ts(0, 5, "kept", 1), _ts(0, 5, "kept", 2)],
        clusters_=[], n_regimes_=2,
    )
    segs = model_to_rows(model, model_id="m", task="t", params={}, clocks=[clock]).segments
    assert [s["start_ns"] for s in segs] == [0, int(clock.t_ns[5])]
    assert all(s["end_ns"] > s["start_ns"] for s in segs)


def test_model_id_is_content_keyed():
    a = model_id_for("suturing", {"rho": 0.8}, ["b", "a"])
    assert a == model_id_for("suturing", {"rho": 0.8}, ["a", "b"])
    assert a != model_id_for("suturing", {"rho": 0.9}, ["a", "b"])
    assert a != model_id_for("suturing", {"rho": 0.8}, ["a", "b", "c"])
    assert a.startswith("suturing-")


def test_save_model_atomic_roundtrip_and_no_temp_left(tmp_path):
    path = model_path(tmp_path, "suturing", "m1")
    save_model_atomic(path, {"model": [1, 2], "task": "suturing"})
    assert load_model(path)["model"] == [1, 2]
    assert sorted(p.name for p in path.parent.iterdir()) == ["m1.npz"]


def test_save_model_atomic_keeps_old_file_when_storing_fails(tmp_path):
    path = model_path(tmp_path, "t", "m")
    save_model_atomic(path, {"model": "old"})

    class Unstorable:  # not one of the model classes: the format refuses it
        pass

    with pytest.raises(ModelFormatError, match="Unstorable"):
        save_model_atomic(path, {"model": Unstorable()})
    assert load_model(path)["model"] == "old"
    assert [p.name for p in path.parent.iterdir()] == ["m.npz"]


def test_load_model_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match="bad.pkl"):
        load_model(bad)
    with pytest.raises(FileNotFoundError, match="missing.pkl"):
        load_model(tmp_path / "missing.pkl")


def test_make_task_runner_choices():
    from prefect.task_runners import ThreadPoolTaskRunner
    from prefect_dask import DaskTaskRunner

    assert isinstance(make_task_runner("threads", max_workers=3), ThreadPoolTaskRunner)
    assert isinstance(make_task_runner("dask", "tcp://127.0.0.1:8786"), DaskTaskRunner)
    with pytest.raises(ValueError, match="unknown task runner 'spark'"):
        make_task_runner("spark")
    with pytest.raises(ValueError, match="--dask-address needs --runner dask"):
        make_task_runner("threads", "tcp://x:1")


def test_format_summary_lists_counts_reasons_and_models():
    s = RunSummary(n_files=4, ingested=["a"], salvaged=["b"], skipped=["c.mcap"],
                   rejected=[Rejection("d.mcap", "not_mcap", "bad magic")],
                   trained=[TaskTraining("suturing", "suturing-1", 2, 5, True)])
    text = format_summary(s.finish())
    counts = {ln.split("  ")[0]: ln.split()[-1] for ln in text.splitlines() if "  " in ln}
    assert counts["rejected"] == "1" and counts["salvaged"] == "1" and counts["ingested"] == "1"
    assert "d.mcap: not_mcap: bad magic" in text
    assert "suturing" in text and "5 clusters from 2 procedures" in text
    assert s.ok
    s.failed.append(Rejection("e.mcap", "OSError", "disk gone"))
    assert not s.ok and "FAILED" in format_summary(s)


def test_the_summarys_time_says_what_the_flows_took_and_what_the_whole_command_took():
    s = RunSummary(elapsed_s=17.7)
    assert format_summary(s).splitlines()[-1].split() == ["time", "taken", "17.7", "s", "in",
                                                          "the", "flows"]
    s.command_s = 37.3  # set by `tsc-pipeline run`: Prefect's start-up and shutdown included
    assert "17.7 s in the flows (37.3 s with Prefect's start-up)" in format_summary(s)


_REPO = Path(__file__).resolve().parents[1]

#: Run in a fresh interpreter: import ``flows``, note whether that imported Prefect, then
#: report the environment and the settings Prefect reads from it.
_IMPORT_FLOWS_CHILD = """
import json, os, sys
import flows
prefect_imported_by_flows = "prefect" in sys.modules
from prefect.settings import get_current_settings
settings = get_current_settings()
print(json.dumps({
    "env": {key: os.environ.get(key) for key in flows.PREFECT_ENV_DEFAULTS},
    "prefect_imported_by_flows": prefect_imported_by_flows,
    "startup_timeout": settings.server.ephemeral.startup_timeout_seconds,
    "analytics_enabled": settings.server.analytics_enabled,
}))
"""


def _import_flows_in_a_child(**preset: str) -> dict:
    """What a new interpreter sees after ``import flows`` when none of
    :data:`flows.PREFECT_ENV_DEFAULTS` is in its environment except ``preset``."""
    import flows

    env = {k: v for k, v in os.environ.items() if k not in flows.PREFECT_ENV_DEFAULTS}
    env.update(preset)
    env["PYTHONPATH"] = str(_REPO)
    out = subprocess.run([sys.executable, "-c", _IMPORT_FLOWS_CHILD], cwd=_REPO, env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_importing_flows_sets_every_prefect_default_before_prefect_reads_its_settings():
    import flows

    seen = _import_flows_in_a_child()
    assert seen["env"] == flows.PREFECT_ENV_DEFAULTS
    # flows sets them without importing Prefect, so Prefect's settings are read afterwards
    # and see them.
    assert seen["prefect_imported_by_flows"] is False
    timeout = flows.PREFECT_ENV_DEFAULTS["PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS"]
    assert seen["startup_timeout"] == int(timeout)
    assert seen["analytics_enabled"] is False


def test_importing_flows_keeps_a_prefect_setting_the_caller_already_made():
    import flows

    key = "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS"
    assert flows.PREFECT_ENV_DEFAULTS[key] != "45"
    seen = _import_flows_in_a_child(**{key: "45"})
    assert seen["env"] == {**flows.PREFECT_ENV_DEFAULTS, key: "45"}
    assert seen["startup_timeout"] == 45


# --- the real flows under Prefect, end to end ------------------------------------------------

from tests.conftest import TEST_RATE_HZ, run_flows, sql_rows  # noqa: E402


def _check_segments_cover_procedures(data):
    procs = dict((p, (s, e, n)) for p, s, e, n in sql_rows(
        data, "SELECT procedure_id, start_ns, end_ns, n_frames FROM procedures"))
    rows = sql_rows(data, "SELECT procedure_id, segment_index, start_ns, end_ns, start_cluster_id, "
                    "end_cluster_id, start_frame, end_frame FROM current_segments "
                    "ORDER BY procedure_id, segment_index")
    by = {}
    for r in rows:
        by.setdefault(r[0], []).append(r[1:])
    assert set(by) == set(procs)  # every procedure is segmented by its task's current model
    for pid, segs in by.items():
        start, end, n_frames = procs[pid]
        assert [s[0] for s in segs] == list(range(len(segs)))
        assert segs[0][1] == start and segs[-1][2] == end
        # in lake frames too: the model reads every k-th row, the last segment ends at the last
        assert segs[0][5] == 0 and segs[-1][6] == n_frames
        assert all(a[6] == b[5] for a, b in zip(segs, segs[1:], strict=False))
        assert all(a[2] == b[1] for a, b in zip(segs, segs[1:], strict=False))
        assert segs[0][3] is None and segs[-1][4] is None


@pytest.mark.slow
def test_nightly_end_to_end_two_tasks(prefect_harness, sim_recordings, tmp_path):
    from flows.artifacts import load_model, model_path
    from ingest import features as F
    from ingest import lake

    data = tmp_path / "data"
    s = run_flows([sim_recordings], data)
    assert s.ok, (s.failed, s.failed_tasks)
    assert s.n_files == 9  # 3 + 3 + truncated + not-MCAP + copy
    assert len(s.ingested) == 6 and len(s.salvaged) == 1 and len(s.skipped) == 1
    assert [r.reason for r in s.rejected] == ["not_mcap"]
    assert sorted(s.tasks_retrained) == ["circle_cutting", "suturing"]

    assert sql_rows(data, "SELECT task, count(*) FROM procedures GROUP BY task ORDER BY task") == [
        ("circle_cutting", 3), ("suturing", 4)]
    assert sql_rows(data, "SELECT count(*) FROM rejected_recordings") == [(1,)]
    models = sql_rows(data, "SELECT task, model_id, n_procedures FROM models WHERE is_current "
                      "ORDER BY task")
    assert [(t, n) for t, _, n in models] == [("circle_cutting", 3), ("suturing", 4)]
    _check_segments_cover_procedures(data)
    # kept transitions carry a cluster of their model, others none
    assert sql_rows(data, "SELECT count(*) FROM transitions WHERE (status = 'kept') "
                    "!= (cluster_id IS NOT NULL)") == [(0,)]
    for task, model_id, _ in models:
        art = load_model(model_path(data, task, model_id))
        assert art["model_id"] == model_id and len(art["procedure_ids"]) == len(
            art["model"].transitions_)
        scaler = F.TaskStandardizer.from_dict(art["standardizer"])
        for pid in lake.list_procedures(data, task):
            ff = F.read_features(data, task, pid)
            assert ff.columns == scaler.columns
            assert ff.X.shape[0] == lake.read_kinematics(data, task, pid).num_rows

    # Same folder again: nothing new is ingested or published.
    again = run_flows([sim_recordings], data)
    assert again.ok and not again.ingested and not again.salvaged and not again.trained
    assert len(again.skipped) == 8
    assert sql_rows(data, "SELECT task, model_id, n_procedures FROM models WHERE is_current "
                    "ORDER BY task") == models
    assert sql_rows(data, "SELECT count(*) FROM models") == [(2,)]
    assert sql_rows(data, "SELECT count(*) FROM rejected_recordings") == [(1,)]


@pytest.mark.slow
def test_new_procedure_retrains_only_its_task(prefect_harness, sim_recordings,
                                              extra_suturing_recording, tmp_path):
    data = tmp_path / "data"
    assert run_flows([sim_recordings], data).ok
    before = dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))
    s = run_flows([sim_recordings, extra_suturing_recording], data)
    assert s.ok and s.ingested == ["suturing_extra_001"]
    assert s.tasks_retrained == ["suturing"]
    after = dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))
    assert after["circle_cutting"] == before["circle_cutting"]
    assert after["suturing"] != before["suturing"]
    assert sql_rows(data, "SELECT is_current FROM models WHERE model_id = ?",
              [before["suturing"]]) == [(False,)]
    assert sql_rows(data, "SELECT n_procedures FROM models WHERE model_id = ?",
              [after["suturing"]]) == [(5,)]
    _check_segments_cover_procedures(data)


@pytest.mark.slow
def test_changed_parameters_refit_and_old_parameters_bring_the_old_model_back(
        prefect_harness, sim_recordings, tmp_path):
    data = tmp_path / "data"
    assert run_flows([sim_recordings], data).ok
    first = dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))
    # no new recording, other rho: every task is refitted and the new models are current
    s = run_flows([sim_recordings], data, rho=0.6)
    assert s.ok and not s.ingested and sorted(s.tasks_retrained) == sorted(first)
    second = dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))
    assert all(second[t] != first[t] for t in first)
    assert sql_rows(data, "SELECT DISTINCT params->>'rho' FROM models WHERE is_current") == [
        ("0.6",)]
    # back to the default: the first models are current again, nothing is stored twice
    assert run_flows([sim_recordings], data).ok
    assert dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current")) == first
    assert sql_rows(data, "SELECT count(*) FROM models") == [(2 * len(first),)]
    # and the same parameters once more: nothing to retrain
    assert run_flows([sim_recordings], data).tasks_retrained == []
    _check_segments_cover_procedures(data)


@pytest.mark.slow
def test_a_code_upgrade_refits_under_a_new_model_id(prefect_harness, sim_recordings, tmp_path,
                                                     monkeypatch):
    import flows.training_flow as training
    from flows.artifacts import load_model, model_path

    data = tmp_path / "data"
    assert run_flows([sim_recordings], data).ok
    first = dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))
    # the same recordings and parameters with other TSC code: refitted, new ids, old kept
    monkeypatch.setattr(training, "code_version", lambda *modules: "0123456789abcdef")
    s = run_flows([sim_recordings], data)
    assert s.ok and sorted(s.tasks_retrained) == sorted(first)
    second = dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))
    assert all(second[t] != first[t] for t in first)
    assert sql_rows(data, "SELECT DISTINCT params->>'code_version' FROM models "
                          "WHERE is_current") == [("0123456789abcdef",)]
    assert sql_rows(data, "SELECT count(*) FROM models") == [(2 * len(first),)]
    for task, model_id in {**first, **second}.items():  # every model keeps its own file
        assert load_model(model_path(data, task, model_id))["model_id"] == model_id
    assert run_flows([sim_recordings], data).tasks_retrained == []  # and only once
    _check_segments_cover_procedures(data)


@pytest.mark.slow
def test_ingest_only_stops_before_training(prefect_harness, sim_recordings, tmp_path):
    from ingest import lake

    data = tmp_path / "data"
    s = run_flows([sim_recordings], data, ingest_only=True)
    assert s.ok and len(s.ingested) == 6 and not s.trained
    assert sql_rows(data, "SELECT count(*) FROM procedures") == [(7,)]
    assert sql_rows(data, "SELECT count(*) FROM models") == [(0,)]
    assert not (data / "lake" / "features").exists()
    assert sorted(lake.list_tasks(data)) == ["circle_cutting", "suturing"]


@pytest.mark.slow
def test_fit_task_is_cached_by_content(prefect_harness, sim_recordings, tmp_path):
    """The fit's cache key is the parameters + sorted sha256s: the same content hits the
    cache (even from another path), other parameters do not."""
    from prefect import flow

    import warehouse
    from flows.artifacts import data_root_id
    from flows.features_flow import build_task_features
    from flows.ingest_flow import ingest_flow
    from flows.training_flow import fit_task_model, model_params

    data = tmp_path / "data"
    ingest_flow([str(sim_recordings / "circle_cutting")], str(data), None, TEST_RATE_HZ)
    with warehouse.reader(data) as con:
        procs = warehouse.procedures_for_task(con, "circle_cutting")

    data_id = data_root_id(data)

    @flow
    def fit_twice(params_a, params_b):
        tf = build_task_features(str(data), "circle_cutting",
                                 [p["procedure_id"] for p in procs])
        s1 = fit_task_model(str(data), data_id, "circle_cutting", procs, params_a, tf.standardizer,
                            return_state=True)
        # same content, procedures listed in another order and with other source paths
        moved = [dict(p, source_uri="/elsewhere/" + p["procedure_id"]) for p in procs[::-1]]
        s2 = fit_task_model(str(data), data_id, "circle_cutting", moved, params_a, tf.standardizer,
                            return_state=True)
        s3 = fit_task_model(str(data), data_id, "circle_cutting", procs, params_b, tf.standardizer,
                            return_state=True)
        return s1, s2, s3

    s1, s2, s3 = fit_twice(model_params(rho=0.8), model_params(rho=0.6))
    assert s1.name == "Completed" and s2.name == "Cached" and s3.name == "Completed"
    assert s1.result().model_id == s2.result().model_id != s3.result().model_id


def test_the_shortest_regime_segment_is_a_duration_at_any_model_rate():
    from flows.defaults import MIN_SEGMENT_S, MODEL_RATE_HZ
    from flows.training_flow import model_params

    assert model_params()["min_segment_frames"] == round(MIN_SEGMENT_S * MODEL_RATE_HZ)
    assert model_params(model_rate_hz=30.0)["min_segment_frames"] == round(MIN_SEGMENT_S * 30)
    assert model_params(model_rate_hz=0.1)["min_segment_frames"] == 1


def test_every_parameter_the_fit_uses_makes_a_task_refit():
    """A model fitted with another value of any estimator parameter the pipeline sets (a new
    default after an upgrade included) is refitted by the next night, not kept."""
    from flows.training_flow import REFIT_PARAM_KEYS, _estimator, model_params

    params = model_params(rate_hz=30.0, model_rate_hz=10.0)
    fitted = _estimator(params, ["x"]).get_params()
    chosen = {k for k in params if k in fitted}
    assert chosen and chosen <= set(REFIT_PARAM_KEYS)
    assert set(REFIT_PARAM_KEYS) == chosen | {"model_rate_hz", "code_version"}


def test_code_version_follows_the_source(tmp_path, monkeypatch):
    from flows.artifacts import code_version

    pkg = tmp_path / "tscv_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    v1 = code_version("tscv_pkg")
    code_version.cache_clear()
    assert code_version("tscv_pkg") == v1
    (pkg / "a.py").write_text("X = 2\n")
    code_version.cache_clear()
    assert code_version("tscv_pkg") != v1
    with pytest.raises(ModuleNotFoundError, match="no_such_pkg_xyz"):
        code_version("no_such_pkg_xyz")


@pytest.mark.slow
def test_ingest_task_is_cached_by_content_not_path(prefect_harness, sim_recordings, tmp_path,
                                                   monkeypatch):
    """A run that died after writing the lake but before recording the row: the next run
    (here with the file moved and renamed) reuses the cached outcome instead of re-reading."""
    import shutil

    import warehouse
    from flows.ingest_flow import ingest_flow
    from ingest import pipeline

    src = next((sim_recordings / "circle_cutting").glob("*.mcap"))
    first = tmp_path / "a" / src.name
    first.parent.mkdir()
    shutil.copy(src, first)
    data = tmp_path / "data"
    rep = ingest_flow([str(first)], str(data), None, TEST_RATE_HZ)
    assert rep.ingested == [src.stem]
    warehouse.warehouse_path(data).unlink()  # the row is lost, the lake file stays

    moved = tmp_path / "b" / "renamed.mcap"
    moved.parent.mkdir()
    shutil.move(first, moved)
    calls = []
    real = pipeline.ingest_file
    monkeypatch.setattr(pipeline, "ingest_file", lambda *a, **k: calls.append(a) or real(*a, **k))
    rep = ingest_flow([str(moved)], str(data), None, TEST_RATE_HZ)
    assert rep.ingested == [src.stem] and calls == []
    assert sql_rows(data, "SELECT procedure_id, source_uri FROM procedures") == [
        (src.stem, str(moved.resolve()))]


def test_an_empty_model_is_flagged_in_its_models_row_and_the_run_summary():
    from tsc import TransitionStateClustering

    rng = np.random.default_rng(0)
    demos = [rng.normal(0, 0.05, (80, 2)) + np.where(np.arange(80)[:, None] >= 40, 5.0, 0.0)
             for _ in range(4)] + [rng.normal(0, 0.05, (80, 2))]
    model = TransitionStateClustering(rho=1.0, random_state=0).fit(demos)
    clocks = [_clock(f"p{i}", 80, 10 * S) for i in range(5)]
    rows = model_to_rows(model, model_id="m-empty", task="suturing", params={}, clocks=clocks)
    assert rows.model["n_transition_clusters"] == 0
    assert rows.model["empty_reason"] == model.empty_reason_ and "rho <=" in model.empty_reason_
    assert rows.model["n_procedures_without_transitions"] == 5
    summary = RunSummary(trained=[TaskTraining("suturing", "m-empty", 5, 0, True,
                                               model.empty_reason_, 5)])
    text = format_summary(summary.finish())
    assert "FLAGGED EMPTY MODEL: no kept cluster" in text
    assert "5 of 5 procedures got no kept transition" in text
    kept = TransitionStateClustering(rho=0.8, random_state=0).fit(demos)
    row = model_to_rows(kept, model_id="m", task="suturing", params={}, clocks=clocks).model
    assert row["empty_reason"] is None and row["n_procedures_without_transitions"] == 1


def test_the_models_row_names_the_procedure_its_aligned_clock_is_the_timeline_of():
    from tsc import TransitionStateClustering
    from tsc.clock import reference_demo

    rng = np.random.default_rng(1)
    demos = [rng.normal(0, 0.05, (80, 2)) + np.where(np.arange(80)[:, None] >= 30 + 4 * i,
                                                     5.0, 0.0) for i in range(5)]
    clocks = [_clock(f"p{i}", 80, 10 * S) for i in range(5)]
    aligned = TransitionStateClustering(rho=0.8, random_state=0, repeat_clock="aligned")
    row = model_to_rows(aligned.fit(demos), model_id="m", task="suturing", params={},
                        clocks=clocks).model
    assert row["clock_reference_procedure"] == f"p{reference_demo(demos)}"
    duration = TransitionStateClustering(rho=0.8, random_state=0).fit(demos)
    row = model_to_rows(duration, model_id="m", task="suturing", params={}, clocks=clocks).model
    assert row["clock_reference_procedure"] is None
    del duration.__dict__["clock_reference_demo_"]  # a model file from before it existed
    row = model_to_rows(duration, model_id="m", task="suturing", params={}, clocks=clocks).model
    assert row["clock_reference_procedure"] is None
